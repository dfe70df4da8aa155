"""No orphans, no twins: a supervised service dies with its supervisor, and no service starts beside a
live copy of itself.

- First line: `sarl up` puts its pid in SARL_SUPERVISOR_PID; the service asks Linux (prctl
  PR_SET_PDEATHSIG) to send it SIGTERM when that parent dies, even by SIGKILL, and exits at once if the
  parent is already gone (it may die between the fork and the prctl). Linux sends it when the *thread*
  that forked the service ends, so the supervisor forks from one thread that lives as long as it does.
- Second line, `Watchdog`: a thread that stops the service when its parent is no longer the supervisor
  or its session has had no router for `grace` seconds (the router runs inside `sarl up`).
- Twins: before a service declares its liveliness token it asks whether the token is already alive
  (`refuse_twin`); a live one means another process serves the same service and instance.
"""

from __future__ import annotations

import ctypes
import logging
import os
import signal
import threading
import time

import zenoh

SUPERVISOR_PID_ENV = "SARL_SUPERVISOR_PID"
_PR_SET_PDEATHSIG = 1
log = logging.getLogger("sarl.process_guard")


class TwinError(SystemExit):
    """A live token of the same service and instance exists: refuse to start (exit status 1)."""


def supervisor_pid() -> int | None:
    """The supervisor's pid if this process was started by `sarl up` (and the variable is sane)."""
    text = os.environ.get(SUPERVISOR_PID_ENV, "")
    return int(text) if text.isascii() and text.isdigit() and int(text) > 1 else None


def die_with_supervisor() -> int | None:
    """Under `sarl up`: SIGTERM this process when the supervisor dies. Exits if it is already gone.
    Returns the supervisor's pid, or None when not supervised."""
    pid = supervisor_pid()
    if pid is None:
        return None
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0) != 0:
            log.warning("prctl(PR_SET_PDEATHSIG) failed (errno %d); the watchdog alone guards", ctypes.get_errno())
    except (OSError, AttributeError):  # not Linux: the watchdog alone guards
        log.warning("no prctl here; the watchdog alone guards against orphaning")
    if os.getppid() != pid:
        raise SystemExit(f"the supervisor (pid {pid}) is gone; not starting")
    return pid


class Watchdog:
    """Stops a supervised service (`on_lost(reason)`) when its supervisor or its router goes away."""

    def __init__(self, session: zenoh.Session, parent: int, on_lost, grace: float = 3.0, period: float = 0.25):
        self.session, self.parent, self.on_lost, self.grace, self.period = session, parent, on_lost, grace, period
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="process-guard", daemon=True)

    def start(self) -> Watchdog:
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()

    def _run(self) -> None:
        no_router_since: float | None = None
        while not self._stop.wait(self.period):
            if os.getppid() != self.parent:
                return self.on_lost(f"the supervisor (pid {self.parent}) is gone")
            try:
                routers = self.session.info.routers_zid()
            except Exception:  # the session is closing under us: nothing left to guard
                return None
            now = time.monotonic()
            if routers:
                no_router_since = None
            elif no_router_since is None:
                no_router_since = now
            elif now - no_router_since > self.grace:
                return self.on_lost(f"no router for {self.grace:.1f} s")


def refuse_twin(session: zenoh.Session, token_key: str, timeout: float = 2.0) -> None:
    """Raise TwinError if `token_key` is already alive on the network."""
    for reply in session.liveliness().get(token_key, timeout=timeout):
        if reply.ok is not None:
            raise TwinError(
                f"{token_key} is already alive: another process serves this service and instance; "
                "stop it first (or give this one another --robot)"
            )
