"""What every service process shares: signals, one session, a liveliness token, the topology's key
rules, decode-or-drop.

Usage, in a service's `main`:

    with ServiceRuntime("environment", robot, session_config) as rt:
        ... declare entities (each checked against schemas/topology.toml) ...
        while not rt.stopping: take work from an Inbox (services/inbox.py) or a queue

SIGINT and SIGTERM set the stop event; leaving the block undeclares everything and closes the session
(an unclosed session with Python callbacks hangs the interpreter at exit: docs/zenoh.md).
A malformed message is logged, counted in `rt.dropped` and dropped; the service keeps serving.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from typing import TypeVar

import zenoh

from schemas import keys
from schemas.codec import CodecError, decode, encode
from schemas.errors import SarlError
from schemas.messages import Message, ServiceStatus
from schemas.topology import ServiceSpec, Topology, default_topology
from services.malloc_tuning import return_big_buffers
from services.options import ConfigError
from services.process_guard import Watchdog, die_with_supervisor, refuse_twin
from services.queries import query, reply_error, reply_ok
from services.session import SessionConfig, hint, open_session

M = TypeVar("M", bound=Message)


#: A service's exit status for an error that restarting it cannot mend (a bad config or file, corrupt state):
#: sysexits' EX_CONFIG. The supervisor stops at once on it with the service's own line, instead of retrying.
EXIT_UNMENDABLE = 78


def run_command(main: Callable[[], int | None], name: str = "sarl", config_exit: int = 1) -> int:
    """Run a command's `main` the way a user sees it: a bad file (ConfigError), no router or a port taken
    is one line on stderr and exit 1 (a bad file: `config_exit`, which a service run by the supervisor
    sets to EXIT_UNMENDABLE), and Ctrl-C that reached here is exit 130, not a traceback."""
    try:
        return int(main() or 0)
    except ConfigError as exc:
        print(f"{name}: {exc}", file=sys.stderr)
        return config_exit
    except ConnectionError as exc:
        print(f"{name}: {hint(exc)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{name}: interrupted", file=sys.stderr)
        return 130


def setup_logging(level: int = logging.INFO) -> None:
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)-7s %(name)s: %(message)s", force=True)


def set_from_signal_handler(event: threading.Event) -> None:
    """Set `event` from a signal handler without deadlocking.

    The handler runs on the main thread between two bytecodes; if that thread is inside `event.wait()` it
    may hold the event's (non-reentrant) lock, and `event.set()` would wait for itself forever. A helper
    thread takes the lock once the interrupted wait has let go of it.
    """
    threading.Thread(target=event.set, name="signal-stop", daemon=True).start()


def check_identity(user: str | None, spec: ServiceSpec, instance: str) -> None:
    """ConfigError when a per-robot service or client would run under another robot's identity (its
    credentials name `<service>.<robot>`, docs/security.md): the router would drop everything it sends,
    so it fails here in one line instead."""
    if user is None or not spec.per_robot:
        return
    expected = spec.identity(instance)
    if user != expected:
        raise ConfigError(
            f"SARL_ZENOH_CREDENTIALS are those of {user!r}, but this {spec.name} serves robot {instance!r}: "
            f"use credentials/{expected} (a robot's identity may use that robot's keys only)"
        )


class UndeclaredKey(SarlError, PermissionError):
    """A service tried to use a key that schemas/topology.toml does not give it."""


class ServiceRuntime:
    def __init__(
        self,
        service: str,
        instance: str = "0",
        session: SessionConfig | None = None,
        handle_signals: bool = True,
        topology: Topology | None = None,
    ):
        self.service, self.instance = service, instance
        return_big_buffers()  # a flood of big messages leaves no resident memory behind (services/malloc_tuning.py)
        spec = (topology or default_topology()).spec(service)
        cfg = session or SessionConfig.from_env()  # ConfigError: bad credentials, an expired certificate
        # what it may be sent, from its keys' schemas: anything bigger is dropped by zenoh before it is buffered
        self.session_config = dataclasses.replace(
            cfg, max_message_bytes=cfg.max_message_bytes or spec.max_receive_bytes()
        )
        check_identity(self.session_config.user, spec, instance)
        self.allowed = {kind: [zenoh.KeyExpr(k) for k in ks] for kind, ks in spec.allowed(instance).items()}
        self.log = logging.getLogger(f"sarl.{service}")
        self.stop_event = threading.Event()
        self.dropped: collections.Counter[str] = collections.Counter()
        self.counters: dict[str, list[int]] = {}  # drops counted elsewhere (a one-item list each), by cause
        self.session: zenoh.Session | None = None
        self._token = None
        self._declared: list = []
        self._watchdog: Watchdog | None = None
        self.started = time.monotonic()
        self.last_error: tuple[float, str] | None = None  # (time.monotonic(), what)
        self.figures: Callable[[], dict[str, int]] | None = None  # the service's own counters, for status
        self._handle_signals = handle_signals and threading.current_thread() is threading.main_thread()

    # ------------------------------------------------------------------------------- lifecycle

    def __enter__(self) -> ServiceRuntime:
        supervisor = die_with_supervisor()  # before anything that could leave an orphan behind
        if self._handle_signals:
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, self._on_signal)
        self.session = open_session(self.session_config)
        if supervisor is not None:
            self._watchdog = Watchdog(self.session, supervisor, self._lost).start()
        return self

    def announce(self) -> None:
        """Declare the liveliness token: the supervisor starts dependants once it sees it. A token already
        alive means a twin of this service: TwinError (exit status 1)."""
        refuse_twin(self._session, keys.alive(self.service, self.instance))
        status_key = keys.service_status(self.service, self.instance)
        if any(a.includes(zenoh.KeyExpr(status_key)) for a in self.allowed.get("queryables", [])):
            self.queryable(status_key, self._on_status)  # services answer `sarl status`; clients need not
        self._token = self._session.liveliness().declare_token(keys.alive(self.service, self.instance))
        self.log.info("ready (%s)", keys.alive(self.service, self.instance))

    def flush(self, timeout: float = 2.0) -> None:
        """Wait until what this session has put so far has most likely left for the router: a query sent
        after the puts, at the same default priority, follows them on the link, so its answer means they
        are out (a put at another priority may not be). Called before the session closes, so the last
        message of a run (an agent's last trajectory) is not lost with the process; acknowledgements, not
        this, are what make delivery certain (docs/reliability.md)."""
        if self.session is None:
            return
        with contextlib.suppress(Exception):
            for _ in self.session.liveliness().get(keys.alive(self.service, self.instance), timeout=timeout):
                pass

    def __exit__(self, *exc) -> None:
        self.flush()
        self.stop_event.set()
        if self._watchdog is not None:
            self._watchdog.close()
        for entity in [*reversed(self._declared), self._token]:
            if entity is not None:
                with contextlib.suppress(Exception):  # already gone with the session
                    entity.undeclare()
        if self.session is not None:
            self.session.close()
            self.session = None
        if self.all_drops():
            self.log.info("dropped messages: %s", self.all_drops())

    def all_drops(self) -> dict[str, int]:
        """Drops by cause: those counted as they happened and those of `counters` (kept by receive paths)."""
        return {**self.dropped, **{where: c[0] for where, c in self.counters.items() if c[0]}}

    def status(self) -> ServiceStatus:
        """This service's account: drops by cause, the newest error and `figures()`."""
        last = ""
        if self.last_error is not None:
            when, text = self.last_error
            last = f"{time.monotonic() - when:.0f} s ago: {text}"[:4096]
        return ServiceStatus(
            service=self.service,
            instance=self.instance,
            pid=os.getpid(),
            uptime_s=time.monotonic() - self.started,
            dropped=self.all_drops(),
            last_error=last,
            figures=self.figures() if self.figures is not None else {},
        )

    def _on_status(self, q: zenoh.Query) -> None:
        with self.guard("status query", q):
            reply_ok(q, keys.service_status(self.service, self.instance), self.status())

    def _lost(self, reason: str) -> None:
        self.log.error("%s: stopping", reason)
        self.stop_event.set()

    def _on_signal(self, signum, _frame) -> None:
        set_from_signal_handler(self.stop_event)

    @property
    def stopping(self) -> bool:
        return self.stop_event.is_set()

    def stop(self) -> None:
        self.stop_event.set()

    @property
    def _session(self) -> zenoh.Session:
        if self.session is None:
            raise RuntimeError(f"{self.service}: the session is not open (use the runtime as a context manager)")
        return self.session

    # ---------------------------------------------------------------------------- declarations

    def check(self, kind: str, key: str) -> str:
        """`key` if the topology lets this service use it as `kind`; UndeclaredKey otherwise."""
        expr = zenoh.KeyExpr(key)
        if not any(a.includes(expr) for a in self.allowed[kind]):
            raise UndeclaredKey(
                f"{self.service} {kind} {key}, which schemas/topology.toml does not give it "
                f"({kind}: {', '.join(str(a) for a in self.allowed[kind]) or 'none'})"
            )
        return key

    def subscribe(self, key: str, handler, **kwargs):
        sub = self._session.declare_subscriber(self.check("subscribes", key), handler, **kwargs)
        self._declared.append(sub)
        return sub

    def watch_token(self, token_key: str, on_change: Callable[[bool], None]):
        """`on_change(True)` when the liveliness token `token_key` appears (at once if it is already alive),
        `on_change(False)` when it goes."""
        sub = self._session.liveliness().declare_subscriber(
            self.check("watches", token_key),
            lambda sample: on_change(sample.kind == zenoh.SampleKind.PUT),
            history=True,
        )
        self._declared.append(sub)
        return sub

    def queryable(self, key: str, handler, **kwargs):
        q = self._session.declare_queryable(self.check("queryables", key), handler, **kwargs)
        self._declared.append(q)
        return q

    def publisher(self, key: str, **kwargs):
        pub = self._session.declare_publisher(self.check("publishes", key), **kwargs)
        self._declared.append(pub)
        return pub

    def put(self, key: str, message: Message, **kwargs) -> None:
        self._session.put(self.check("publishes", key), encode(message), **kwargs)

    def query(self, key: str, request: Message | None, reply_type: type[M], timeout: float = 5.0) -> M:
        return query(self._session, self.check("queries", key), request, reply_type, timeout)

    # -------------------------------------------------------------------------------- decoding

    def decode_or_drop(self, model: type[M], payload, where: str) -> M | None:
        """Decode a payload; on failure log it, count it under `where` and return None."""
        try:
            return decode(model, payload)
        except CodecError as exc:
            self.count_drop(where, exc)
            return None

    def decode_query(self, q: zenoh.Query, model: type[M], where: str) -> M | None:
        """Decode a query's payload; a malformed one is counted and answered with the reason, and None returned."""
        try:
            return decode(model, q.payload if q.payload is not None else b"")
        except CodecError as exc:
            self.count_drop(where, exc)
            reply_error(q, "invalid", f"malformed {model.__name__}: {exc}")
            return None

    @contextlib.contextmanager
    def guard(self, where: str, query: zenoh.Query | None = None):
        """Handle one message inside this block: an exception the handler did not expect is logged with
        its traceback, counted as a drop under `where` and, for a query, answered with an error. One
        message never stops the service."""
        try:
            yield
        except Exception as exc:  # the point: whatever one message raises, serving goes on
            self.dropped[f"{where}: unexpected error"] += 1
            self.last_error = (time.monotonic(), f"{where}: {type(exc).__name__}: {exc}")
            self.log.exception("unexpected error handling %s; dropped", where)
            if query is not None:
                with contextlib.suppress(Exception):  # it may have been answered already
                    reply_error(query, "internal", f"{where} failed: {type(exc).__name__}: {exc}")

    def count_drop(self, where: str, reason: object) -> None:
        self.dropped[where] += 1
        self.last_error = (time.monotonic(), f"{where}: {reason}")
        self.log.warning("dropped a message on %s (%d so far): %s", where, self.dropped[where], reason)
