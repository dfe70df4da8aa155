"""Helpers for tests that run real services: free ports, an in-test router, service processes."""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import warnings

import zenoh

from services.session import SessionConfig, open_session
from services.session import free_port as free_port  # the tests' free port is the product's


def error_reply(reply) -> dict:
    """A zenoh error reply's ErrorReply, read as any client would: a msgpack map {code, text}."""
    import msgpack

    return msgpack.unpackb(reply.err.payload.to_bytes())


def error_text(reply) -> str:
    """'code: text' of a zenoh error reply's ErrorReply."""
    err = error_reply(reply)
    return f"{err['code']}: {err['text']}"


def endpoint(port: int, host: str = "127.0.0.1") -> str:
    return f"tcp/{host}:{port}"


@contextlib.contextmanager
def router(port: int):
    """A router session on 127.0.0.1:port (multicast off), closed on exit."""
    session = open_session(SessionConfig(mode="router", connect=(), listen=(endpoint(port),)))
    try:
        yield session
    finally:
        session.close()


@contextlib.contextmanager
def client(port: int):
    session = open_session(SessionConfig(connect=(endpoint(port),)))
    try:
        yield session
    finally:
        session.close()


def service_env(port: int) -> dict[str, str]:
    return {**os.environ, "SARL_ZENOH_CONNECT": endpoint(port), "PYTHONUNBUFFERED": "1"}


def spawn(args: list[str], port: int, **kwargs) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "sarl.cli", *args],
        env=service_env(port),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
        **kwargs,
    )


def stop(proc: subprocess.Popen, sig: int = signal.SIGTERM, timeout: float = 15.0) -> tuple[int, str]:
    """Signal, wait, return (rc, output). Kills the group if it does not exit in time (and says so)."""
    if proc.poll() is None:
        os.killpg(proc.pid, sig)
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate()
        raise AssertionError(f"process did not exit within {timeout} s after signal {sig}:\n{out}") from None
    return proc.returncode, out


def wait_until(cond: threading.Condition, predicate, timeout: float) -> bool:
    """Wait on `cond` (held by the caller) until predicate() holds or `timeout` s pass."""
    deadline = time.monotonic() + timeout
    while not predicate():
        left = deadline - time.monotonic()
        if left <= 0:
            return False
        cond.wait(left)
    return True


def learner_status(session: zenoh.Session, consumed: int, timeout: float = 10.0):
    """The learner's LearnerStatus once it has consumed `consumed` trajectories, or the last one seen when
    `timeout` s pass first (polling the learner's own count: it publishes no event for it)."""
    from schemas import keys
    from schemas.messages import LearnerCommand, LearnerStatus
    from services.queries import query

    deadline = time.monotonic() + timeout
    while True:
        status = query(session, keys.LEARNER_CONTROL, LearnerCommand(command="status"), LearnerStatus)
        if status.trajectories_consumed >= consumed or time.monotonic() > deadline:
            return status
        time.sleep(0.1)


class Tokens:
    """Watches sarl/alive/** on a session; `wait(key)` blocks until the token is there."""

    def __init__(self, session: zenoh.Session):
        self.alive: set[str] = set()
        self.cond = threading.Condition()
        self.sub = session.liveliness().declare_subscriber("sarl/alive/**", self._on, history=True)

    def _on(self, sample) -> None:
        with self.cond:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(str(sample.key_expr))
            else:
                self.alive.discard(str(sample.key_expr))
            self.cond.notify_all()

    def wait(self, key: str, present: bool = True, timeout: float = 20.0) -> bool:
        with self.cond:
            return wait_until(self.cond, lambda: (key in self.alive) == present, timeout)

    def close(self) -> None:
        self.sub.undeclare()


class Collector:
    """Decodes every message on a key into a list; `wait(n)` blocks until n arrived."""

    def __init__(self, session: zenoh.Session, key: str, model):
        from schemas.codec import decode

        self.items: list = []
        self.cond = threading.Condition()
        self._decode = lambda data: decode(model, data)
        self.sub = session.declare_subscriber(key, self._on)

    def _on(self, sample) -> None:
        item = self._decode(sample.payload.to_bytes())
        with self.cond:
            self.items.append(item)
            self.cond.notify_all()

    def wait(self, n: int, timeout: float = 30.0) -> bool:
        with self.cond:
            return wait_until(self.cond, lambda: len(self.items) >= n, timeout)

    def close(self) -> None:
        self.sub.undeclare()


def sh(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(args, capture_output=True, text=True, timeout=30)


class Host:
    """A second host: a network namespace with a veth link to this one (or a loopback fallback)."""

    def __init__(self):
        tag = f"{os.getpid() % 10000}"
        self.ns, self.veth_a, self.veth_b = f"sarl-lrn-{tag}", f"sla{tag}", f"slb{tag}"
        octet = os.getpid() % 200 + 20
        self.robot_ip, self.learner_ip = f"10.213.{octet}.1", f"10.213.{octet}.2"
        self.netns = False

    def __enter__(self) -> Host:
        if shutil.which("ip") and os.geteuid() == 0:
            steps = [
                ("ip", "netns", "add", self.ns),
                ("ip", "link", "add", self.veth_a, "type", "veth", "peer", "name", self.veth_b),
                ("ip", "link", "set", self.veth_b, "netns", self.ns),
                ("ip", "addr", "add", f"{self.robot_ip}/30", "dev", self.veth_a),
                ("ip", "link", "set", self.veth_a, "up"),
                ("ip", "-n", self.ns, "addr", "add", f"{self.learner_ip}/30", "dev", self.veth_b),
                ("ip", "-n", self.ns, "link", "set", self.veth_b, "up"),
                ("ip", "-n", self.ns, "link", "set", "lo", "up"),
            ]
            for step in steps:
                if sh(*step).returncode != 0:
                    self.__exit__()
                    break
            else:
                self.netns = True
        if not self.netns:
            warnings.warn(
                "network namespaces unavailable: the learner runs on a second loopback address, 127.0.0.2", stacklevel=2
            )
            print("netns unavailable: falling back to a second loopback address (127.0.0.2)")
            self.robot_ip = "127.0.0.2"
        return self

    def command(self, argv: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.ns, *argv] if self.netns else argv

    def sarl(self, argv: list[str], env: dict[str, str]) -> subprocess.Popen:
        """`sarl ARGV` on this host (its own process group, output piped; `stop` it)."""
        return subprocess.Popen(
            self.command([sys.executable, "-m", "sarl.cli", *argv]),
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
        )

    def __exit__(self, *exc) -> None:
        sh("ip", "link", "del", self.veth_a)
        sh("ip", "netns", "del", self.ns)
