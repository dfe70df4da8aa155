"""The supervisor (`sarl up`): an embedded zenoh router, then the services in dependency order.

- The router is a zenoh session in router mode inside this process, listening on tcp/127.0.0.1:7447
  (zenoh's default port) unless told otherwise. Its liveliness subscriber on the services' tokens is how
  readiness is seen: a service's dependants start once its token appears (no fixed sleeps).
- A crashed service (non-zero exit, or its token gone for `hung_after` s while the process lives: hung or
  cut off, seen through the 1.5 s lease) is restarted with
  exponential backoff (`RestartPolicy`): 0.5 s, 1 s, 2 s ... capped at 8 s, reset after 10 s of stable
  running, at most 5 restarts in 60 s, then the supervisor gives up loudly and stops everything.
- Each co-located agent and environment are told to talk over a direct peer link (`link="peer"`) at a
  pace fit for the host: `hot` while there are two cores per pair, else `economical` (docs/transport.md).
- The secure profile (`secure=`, `sarl up --secure`; deploy/secure.py): the router listens on TLS only,
  authenticates every session and enforces the topology's access control; each child gets its own
  identity's credentials, and agents talk to their environments through the router (the peer link
  carries no authentication).
- Every child's output is prefixed with its name. Stop (Ctrl-C, SIGTERM, or `stop()`): reverse order,
  SIGTERM to each child's process group, SIGKILL after the grace period; no process is left behind.
"""

from __future__ import annotations

import itertools
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from typing import TextIO

import zenoh

from deploy.secure import SecureProfile
from schemas import keys
from schemas.errors import SarlError
from schemas.messages import ServiceStatus
from schemas.topology import Topology, load_topology
from services.inbox import choose_pace
from services.process_guard import SUPERVISOR_PID_ENV
from services.queries import reply_ok
from services.ros2.main import library_env
from services.runtime import EXIT_UNMENDABLE, set_from_signal_handler
from services.session import SessionConfig, open_session


@dataclass
class RestartPolicy:
    """Exponential backoff with a stability reset and a cap per window. Pure: time is passed in."""

    initial: float = 0.5
    factor: float = 2.0
    maximum: float = 8.0
    stable_after: float = 10.0
    window: float = 60.0
    max_restarts: int = 5
    _delay: float = field(default=0.0, init=False)
    _restarts: list[float] = field(default_factory=list, init=False)

    def on_exit(self, now: float, ran_for: float) -> float | None:
        """Delay before the restart, or None to give up."""
        if ran_for >= self.stable_after:
            self._delay = 0.0
        self._restarts = [t for t in self._restarts if now - t < self.window]
        if len(self._restarts) >= self.max_restarts:
            return None
        self._restarts.append(now)
        self._delay = self.initial if self._delay == 0.0 else min(self._delay * self.factor, self.maximum)
        return self._delay


@dataclass
class Child:
    name: str  # e.g. "environment" or "environment/tb1"
    service: str
    instance: str
    argv: list[str]
    finishes: bool
    policy: RestartPolicy
    identity: str  # its user name under the secure profile: `agent.tb0`, `learner`
    proc: subprocess.Popen | None = None
    started_at: float = 0.0
    restart_at: float | None = None
    done: bool = False
    restarts: int = 0
    token_missing_since: float | None = None
    last_line: str = ""  # the newest line it wrote: what it said before an exit
    pump: threading.Thread | None = None  # reads its output
    first_started: int | None = None  # its place in the order the children first started (`Supervisor.stop`)


class SupervisorError(SarlError, RuntimeError):
    pass


class StartInterrupted(SupervisorError):
    """A stop (SIGINT, SIGTERM) came before every service was up."""


class Supervisor:
    def __init__(
        self,
        robots: tuple[str, ...] = (keys.DEFAULT_ROBOT,),
        topology: Topology | None = None,
        listen: tuple[str, ...] | None = None,
        skip: tuple[str, ...] = (),  # services, or instances ("agent/tb1")
        extra_args: dict[str, list[str]] | None = None,  # by service, or by "service/robot"
        env: dict[str, str] | None = None,
        out: TextIO | None = None,
        ready_timeout: float = 30.0,
        grace: float = 5.0,
        hung_after: float = 5.0,
        startup_grace: float = 10.0,
        remote_timeout: float = 120.0,
        policy_factory: Callable[[], RestartPolicy] = RestartPolicy,
        link: str = "peer",
        pace: str | None = None,
        secure: SecureProfile | None = None,
        enable: tuple[str, ...] = (),  # optional services to start too ("ros2_bridge")
    ):
        self.topology = topology or load_topology()
        unknown = [n for n in enable if not getattr(self.topology.services.get(n), "optional", False)]
        if unknown:
            raise ValueError(f"not optional services of the topology: {', '.join(unknown)}")
        optional = {n for n, s in self.topology.services.items() if s.optional and n not in enable}
        self.robots, self.skip = robots, set(skip) | optional
        if secure is not None:  # the router's endpoints are the profile's: tls/ only, checked again here
            secure = replace(secure, listen=tuple(listen or secure.listen))
            link = "router"
        self.secure = secure
        self.listen = secure.listen if secure else (listen or self.topology.router_listen)
        self.extra_args = extra_args or {}
        self.pace = pace or choose_pace(len(robots))  # hot for one pair per two cores, else economical
        self.ready_timeout, self.grace = ready_timeout, grace
        self.hung_after, self.startup_grace, self.remote_timeout = hung_after, startup_grace, remote_timeout
        self.out = out or sys.stdout
        self._out_lock = threading.RLock()
        self.alive: set[str] = set()
        self._alive_changed = threading.Condition()
        self.children: list[Child] = []
        self.stop_event = threading.Event()
        self.failure: str | None = None
        self.signalled: int | None = None
        self.router = None
        self._spawner = ThreadPoolExecutor(max_workers=1, thread_name_prefix="spawner")
        self._starts = itertools.count()
        self._born = time.monotonic()
        self._env = {
            **os.environ,
            "PYTHONUNBUFFERED": "1",
            "SARL_ZENOH_CONNECT": self.connect_endpoint(),
            SUPERVISOR_PID_ENV: str(os.getpid()),  # services die with us (services/process_guard.py)
            **(env or {}),
        }
        self._env = library_env(self._env)  # the ros2 extra's libraries, for a service that loads rclpy
        for name in self.topology.start_order():
            if name in self.skip:
                continue
            spec = self.topology.services[name]
            for robot in robots if spec.per_robot else ("0",):
                if f"{name}/{robot}" in self.skip:
                    continue
                argv = spec.argv(robot) + self.extra_args.get(name, []) + self.extra_args.get(f"{name}/{robot}", [])
                if spec.peer_link and link == "peer":
                    argv += ["--link", "peer"]
                if spec.peer_link:
                    argv += ["--pace", self.pace]
                label = f"{name}/{robot}" if spec.per_robot and len(robots) > 1 else name
                child = Child(label, name, robot, argv, spec.finishes, policy_factory(), spec.identity(robot))
                self.children.append(child)
        if secure is not None:
            secure.check_fleet(self.topology, robots)  # a robot without its identities fails here, named
            for child in self.children:
                secure.credentials(child.identity)  # a service without its secret fails here, named

    def connect_endpoint(self) -> str:
        """The endpoint a local client uses to reach this router."""
        ep = self.listen[0]
        return ep.replace("0.0.0.0", "127.0.0.1").replace("[::]", "127.0.0.1")

    # ------------------------------------------------------------------------------------ output

    def say(self, name: str, line: str) -> None:
        with self._out_lock:
            self.out.write(f"[{name:<13}] {line.rstrip()}\n")
            self.out.flush()

    def _pump(self, child: Child, stream) -> None:
        for line in iter(stream.readline, ""):
            if line.strip():
                child.last_line = line.strip()
            self.say(child.name, line)
        stream.close()

    # ------------------------------------------------------------------------------------ router

    def _on_liveliness(self, sample) -> None:
        key = str(sample.key_expr)
        with self._alive_changed:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(key)
            else:
                self.alive.discard(key)
            self._alive_changed.notify_all()

    def start_router(self) -> None:
        extra = self.secure.router_settings(self.topology) if self.secure else {}
        limit = self.topology.max_receive_bytes()  # what no service may be sent is dropped here already
        cfg = SessionConfig(mode="router", connect=(), listen=tuple(self.listen), extra=extra, max_message_bytes=limit)
        self.router = open_session(cfg)
        self.router.liveliness().declare_subscriber(keys.ALIVE_ALL, self._on_liveliness, history=True)
        self.router.declare_queryable(keys.service_status("supervisor", "0"), self._on_status)
        profile = " (secure profile: TLS, credentials, access control)" if self.secure else ""
        self.say("supervisor", f"router listening on {', '.join(self.listen)}{profile}")

    def _on_status(self, q) -> None:
        """`sarl status`: the supervisor's own line, with each child's restarts."""
        status = ServiceStatus(
            service="supervisor",
            instance="0",
            pid=os.getpid(),
            uptime_s=time.monotonic() - self._born,
            last_error=self.failure or "",
            restarts={f"{c.service}/{c.instance}": c.restarts for c in self.children},
            figures={"children_running": sum(c.proc is not None and c.proc.poll() is None for c in self.children)},
        )
        reply_ok(q, keys.service_status("supervisor", "0"), status)

    def token(self, child: Child) -> str:
        return keys.alive(child.service, child.instance)

    def wait_alive(self, tokens: set[str], timeout: float, children: tuple[Child, ...] = ()) -> bool:
        """True once every token is alive; False at the timeout or a stop. SupervisorError at once when one
        of `children` exits with EXIT_UNMENDABLE (its own line says why; no wait mends it)."""
        deadline = time.monotonic() + timeout
        with self._alive_changed:
            while not tokens <= self.alive:
                left = deadline - time.monotonic()
                if left <= 0 or self.stop_event.is_set():
                    return False
                self._alive_changed.wait(min(left, 0.2))
                self._unmendable(children)
        return True

    def _unmendable(self, children) -> None:
        for child in children:
            if child.proc is not None and child.proc.poll() == EXIT_UNMENDABLE:
                raise SupervisorError(self._cannot_run(child))

    def _cannot_run(self, child: Child) -> str:
        if child.pump is not None:
            child.pump.join(5.0)  # to the end of its output: its last line says why
        return f"{child.name} cannot run: {child.last_line}"

    # ----------------------------------------------------------------------------------- children

    def _spawn(self, child: Child) -> None:
        # Always from the one spawner thread: Linux sends a child its parent-death signal when the *thread*
        # that forked it ends (services/process_guard.py), and `run` may be on a thread that ends before we do.
        child.proc = self._spawner.submit(
            subprocess.Popen,
            child.argv,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            stdin=subprocess.DEVNULL,
            env={**self._env, **(self.secure.service_env(child.identity) if self.secure else {})},
            start_new_session=True,
        ).result()
        child.started_at, child.restart_at, child.token_missing_since = time.monotonic(), None, None
        if child.first_started is None:
            child.first_started = next(self._starts)
        child.pump = threading.Thread(target=self._pump, args=(child, child.proc.stdout), daemon=True)
        child.pump.start()
        self.say("supervisor", f"started {child.name} (pid {child.proc.pid})")

    def start(self, on_router: Callable[[zenoh.Session], None] | None = None) -> float:
        """Router, then every service in waves: all whose dependencies are alive start together, each wave
        gated on its tokens. `on_router(session)` runs once the router is up and before any service, e.g.
        to subscribe to what the services will publish from their first moment. Returns the cold-start
        time in seconds."""
        t0 = time.monotonic()
        self.start_router()
        if on_router is not None:
            on_router(self.router)
        remote = {s for s in self.skip if self.topology.services.get(s) and self.topology.services[s].remote_ok}
        pending = list(self.children)
        while pending:
            seen_remote = {r for r in remote if keys.alive(r, "0") in self.alive}
            ready_services = {c.service for c in self.children if c not in pending} | seen_remote
            skipped = self.skip - remote
            wave = [
                c
                for c in pending
                if all(d in ready_services or d in skipped for d in self.topology.services[c.service].depends_on)
            ]
            if not wave:
                awaited = {d for c in pending for d in self.topology.services[c.service].depends_on} & remote
                awaited -= seen_remote
                if not awaited:
                    raise SupervisorError("no service can start: check depends_on in the topology")
                # a service on another host is not supervised here, only awaited through its token
                self.say("supervisor", f"waiting for remote {', '.join(sorted(awaited))}")
                tokens = {keys.alive(name, "0") for name in awaited}
                if not self.wait_alive(tokens, self.remote_timeout):
                    if self.stop_event.is_set():
                        raise StartInterrupted(f"stopped while waiting for remote {', '.join(sorted(awaited))}")
                    raise SupervisorError(
                        f"remote service not seen within {self.remote_timeout:.0f} s: {', '.join(sorted(tokens))}"
                    )
                continue
            for child in wave:
                self._spawn(child)
            if not self.wait_alive({self.token(c) for c in wave}, self.ready_timeout, tuple(wave)):
                if self.stop_event.is_set():
                    raise StartInterrupted("stopped while the services were starting")
                missing = sorted(self.token(c) for c in wave if self.token(c) not in self.alive)
                raise SupervisorError(f"not ready within {self.ready_timeout:.0f} s: {', '.join(missing)}")
            for child in wave:
                pending.remove(child)
        elapsed = time.monotonic() - t0
        self.say("supervisor", f"all services ready in {elapsed:.2f} s")
        return elapsed

    def poll(self) -> None:
        """Check the children once: restart the crashed, note the finished."""
        now = time.monotonic()
        for child in self.children:
            if child.done or child.proc is None:
                continue
            rc, hung = child.proc.poll(), False
            if rc is None:
                if child.restart_at is not None or not self._hung(child, now):
                    continue
                self.say(
                    "supervisor",
                    f"{child.name} lost its liveliness token {self.hung_after:.0f} s ago: hung, restarting",
                )
                self._kill(child)
                rc, hung = child.proc.poll(), True
            if child.restart_at is not None:
                if now >= child.restart_at:
                    child.restarts += 1
                    self._spawn(child)
                continue
            if rc == 0 and child.finishes and not hung:  # a hung one that took its SIGTERM well is not done
                child.done = True
                self.say("supervisor", f"{child.name} finished")
                continue
            if rc == EXIT_UNMENDABLE:  # a bad config or corrupt state: restarting cannot mend it
                self.failure = self._cannot_run(child)
                self.say("supervisor", f"ERROR: {self.failure}")
                self.stop_event.set()
                return
            delay = child.policy.on_exit(now, now - child.started_at)
            if delay is None:
                self.failure = f"{child.name} crashed too often (rc={rc}); giving up"
                self.say("supervisor", f"ERROR: {self.failure}")
                self.stop_event.set()
                return
            self.say("supervisor", f"{child.name} exited with {rc}; restarting in {delay:.1f} s")
            child.restart_at = now + delay

    def _hung(self, child: Child, now: float) -> bool:
        """Alive process, token gone for `hung_after` s (longer than the lease, and than an exit takes)."""
        if self.token(child) in self.alive or now - child.started_at < self.startup_grace:
            child.token_missing_since = None
            return False
        if child.token_missing_since is None:
            child.token_missing_since = now
        return now - child.token_missing_since >= self.hung_after

    def finished(self, service: str) -> bool:
        """True when every instance of `service` has finished."""
        mine = [c for c in self.children if c.service == service]
        return bool(mine) and all(c.done for c in mine)

    def run(self, until: Callable[[], bool] | None = None) -> int:
        """Supervise until stopped or until `until()` holds; returns 0, or 1 after giving up.

        On a stop request or a give-up everything is stopped; when `until()` holds the services are
        left running for the caller (who calls `stop()`).
        """
        try:
            while not self.stop_event.is_set():
                self.poll()
                if until is not None and until():
                    return 0
                self.stop_event.wait(0.1)
        except BaseException:
            self.stop()
            raise
        if self.signalled is not None:
            self.say("supervisor", f"got signal {self.signalled}, stopping")
        self.stop()
        return 1 if self.failure else 0

    # ------------------------------------------------------------------------------------- stop

    def _kill(self, child: Child, grace: float | None = None) -> None:
        proc = child.proc
        if proc is None or proc.poll() is not None:
            return
        try:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=self.grace if grace is None else grace)
        except subprocess.TimeoutExpired:
            self.say("supervisor", f"{child.name} ignored SIGTERM; killing")
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=5)
        except ProcessLookupError:
            pass

    def stop(self) -> None:
        """Reverse start order (`_stop_order`), one at a time: TERM, then KILL after the grace period; then
        close the router."""
        self.stop_event.set()
        for child in self._stop_order():
            if child.proc is not None and child.proc.poll() is None:
                self.say("supervisor", f"stopping {child.name} (pid {child.proc.pid})")
            self._kill(child)
        self._spawner.shutdown(wait=False)
        if self.router is not None:
            self.router.close()
            self.router = None

    def _stop_order(self) -> list[Child]:
        """The children in reverse of the order they first started (waves: a service after every one it
        depends on), so each stops before what it needs; never-started ones (nothing to stop) last."""
        started = [c for c in self.children if c.first_started is not None]
        started.sort(key=lambda c: c.first_started, reverse=True)
        return started + [c for c in self.children if c.first_started is None]

    def install_signal_handlers(self) -> None:
        """SIGINT/SIGTERM only set the stop event, from a helper thread: a handler that logged could
        deadlock on the output lock the interrupted main thread may hold, and one that set the event
        itself on the event's own lock (`set_from_signal_handler`)."""

        def handler(signum, _frame):
            self.signalled = signum
            set_from_signal_handler(self.stop_event)

        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, handler)
