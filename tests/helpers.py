"""The tests' one helper module: free ports, an in-test router and client, service processes and their
output, collectors of what a key carries, a second host in a network namespace, and sample messages."""

from __future__ import annotations

import contextlib
import io
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import zenoh

from services.session import SessionConfig, open_session
from services.session import free_port as free_port  # the tests' free port is the product's

#: The repository, and the zenoh configuration a learner on another host runs with.
ROOT = Path(__file__).resolve().parents[1]
REMOTE_LEARNER_CONFIG = ROOT / "deploy" / "remote-learner.json5"


def error_reply(reply) -> dict:
    """A zenoh error reply's ErrorReply, read as any client would: a msgpack map {code, text}."""
    import msgpack

    return msgpack.unpackb(reply.err.payload.to_bytes())


def error_text(reply) -> str:
    """'code: text' of a zenoh error reply's ErrorReply."""
    err = error_reply(reply)
    return f"{err['code']}: {err['text']}"


def tls(port: int, host: str = "127.0.0.1") -> str:
    return f"tls/{host}:{port}"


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


def stop_all(procs, sig: int = signal.SIGTERM, timeout: float = 15.0) -> list[tuple[int, str]]:
    """`stop` every process (None skipped), each even when an earlier one failed to stop; then raises the
    first failure. A failing test leaves no process behind."""
    outputs, failure = [], None
    for proc in procs:
        if proc is None:
            continue
        try:
            outputs.append(stop(proc, sig, timeout))
        except AssertionError as exc:
            failure = failure or exc
    if failure is not None:
        raise failure
    return outputs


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


def service_drops(
    session: zenoh.Session, service: str, instance: str, where: str, at_least: int, timeout: float = 20.0
):
    """The service's ServiceStatus once it has counted `at_least` drops under `where`, or the last one seen
    when `timeout` s pass first (polling its count: a drop publishes no event)."""
    from schemas import keys
    from schemas.messages import ServiceStatus
    from services.queries import query

    deadline = time.monotonic() + timeout
    while True:
        status = query(session, keys.service_status(service, instance), None, ServiceStatus, 5.0)
        if status.dropped.get(where, 0) >= at_least or time.monotonic() > deadline:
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
        self.times: list[float] = []  # time.monotonic() at each item's arrival
        self.cond = threading.Condition()
        self._decode = lambda data: decode(model, data)
        self.sub = session.declare_subscriber(key, self._on)

    def _on(self, sample) -> None:
        item = self._decode(sample.payload.to_bytes())
        with self.cond:
            self.items.append(item)
            self.times.append(time.monotonic())
            self.cond.notify_all()

    def wait(self, n: int, timeout: float = 30.0) -> bool:
        with self.cond:
            return wait_until(self.cond, lambda: len(self.items) >= n, timeout)

    def close(self) -> None:
        self.sub.undeclare()


#: Set by .ci/run: a test that would skip for want of network namespaces (root, iproute2) or of an optional
#: extra (rerun, ray) fails instead, so that CI never passes by skipping what it is meant to run.
REQUIRE_NETNS, REQUIRE_EXTRAS = "SARL_REQUIRE_NETNS", "SARL_REQUIRE_EXTRAS"


def _required(variable: str) -> bool:
    return os.environ.get(variable, "") not in ("", "0")


def skip_or_fail(reason: str, variable: str, module_level: bool = False):
    """Skip with `reason`; where `variable` is set (.ci/run), fail with it instead."""
    import pytest

    if _required(variable):
        pytest.fail(f"{reason}, and {variable} is set: this test may not skip", pytrace=False)
    pytest.skip(reason, allow_module_level=module_level)


def require_extra(module: str, extra: str, module_level: bool = True):
    """Import an optional extra's module, or skip naming the extra (a failure under SARL_REQUIRE_EXTRAS)."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        skip_or_fail(f"the {extra} extra ({module}) is not installed: pip install -e '.[{extra}]'", REQUIRE_EXTRAS,
                     module_level)  # fmt: skip


def has_extra(module: str, extra: str) -> bool:
    """True if an optional extra's module imports; False (with a warning that a check is left out) if not;
    under SARL_REQUIRE_EXTRAS its absence fails the test."""
    import importlib.util
    import warnings

    if importlib.util.find_spec(module) is not None:
        return True
    if _required(REQUIRE_EXTRAS):
        import pytest

        pytest.fail(f"the {extra} extra ({module}) is not installed, and {REQUIRE_EXTRAS} is set", pytrace=False)
    warnings.warn(f"the {extra} extra ({module}) is not installed: its checks in this test are left out", stacklevel=2)
    return False


def netns_missing() -> str | None:
    """Why this machine cannot build a second host (None when it can)."""
    if os.geteuid() != 0 or not shutil.which("ip"):
        return "a second host needs network namespaces: root and iproute2 (`ip`)"
    return None


@contextlib.contextmanager
def second_host_or_none():
    """A `Host` where namespaces can be built; None where they cannot (the test then runs its local half
    only), except under SARL_REQUIRE_NETNS, where that fails."""
    reason = netns_missing()
    if reason is not None:
        if _required(REQUIRE_NETNS):
            import pytest

            pytest.fail(f"{reason}, and {REQUIRE_NETNS} is set", pytrace=False)
        yield None
        return
    with Host() as host:
        yield host


def sh(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(args, capture_output=True, text=True, timeout=30)


class Host:
    """A second host: a network namespace joined to this one by a veth pair (robot_ip here, learner_ip
    there; `sarl.netns.SecondHost`). Building one needs root and iproute2: without them the test is
    skipped, saying why (a failure under SARL_REQUIRE_NETNS, which .ci/run sets); as root a namespace that
    cannot be built fails the test. Nothing falls back
    to a second loopback address, which would not cross a host."""

    def __init__(self):
        from sarl.netns import SecondHost

        # a subnet of this pytest worker's own (gw0, gw1, ... of pytest-xdist), so that two workers' hosts
        # never share one; 10.213.0.x stays for the certificates' fixed address
        worker = int(os.environ.get("PYTEST_XDIST_WORKER", "gw0").removeprefix("gw") or 0)
        self.second = SecondHost(f"lrn{os.getpid() % 10000}", 20 + (worker % 8) * 25 + os.getpid() % 25)
        self.ns, self.veth_a = self.second.ns, self.second.veth_here
        self.robot_ip, self.learner_ip = self.second.here_ip, self.second.there_ip

    def __enter__(self) -> Host:
        from sarl.netns import NamespaceError

        reason = netns_missing()
        if reason is not None:
            skip_or_fail(reason, REQUIRE_NETNS)
        try:
            self.second.__enter__()
        except NamespaceError as exc:
            raise AssertionError(str(exc)) from None
        return self

    def reaches(self, ip: str, port: int) -> bool:
        """True if a TCP connection from this host to ip:port succeeds."""
        probe = f"import socket; socket.create_connection(({ip!r}, {port}), timeout=2).close()"
        return sh(*self.command([sys.executable, "-c", probe])).returncode == 0

    def assert_apart(self, port: int) -> None:
        """This host is another network stack: the router on `port` is reached at robot_ip, and its
        127.0.0.1 is not ours (what a loopback fallback could not show)."""
        assert self.reaches(self.robot_ip, port), f"the other host does not reach {self.robot_ip}:{port}"
        assert not self.reaches("127.0.0.1", port), "the other host shares this host's loopback"

    def command(self, argv: list[str]) -> list[str]:
        return self.second.command(argv)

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
        self.second.__exit__()


class OutputLog(io.StringIO):
    """A supervisor's output, and `wait_for(text)`: until a write holding it, or `timeout` s."""

    def __init__(self):
        super().__init__()
        self.cond = threading.Condition()

    def write(self, text: str) -> int:
        with self.cond:
            n = super().write(text)
            self.cond.notify_all()
            return n

    def wait_for(self, text: str, timeout: float) -> bool:
        with self.cond:
            return self.cond.wait_for(lambda: text in self.getvalue(), timeout)


class Lines:
    """Reads a process's output; `wait(text)` blocks until a line containing it has been seen."""

    def __init__(self, proc):
        self.proc, self.lines, self.ended = proc, [], False
        self.cond = threading.Condition()
        threading.Thread(target=self._read, args=(proc,), daemon=True).start()

    def _read(self, proc) -> None:
        for line in proc.stdout:
            with self.cond:
                self.lines.append(line)
                self.cond.notify_all()
        with self.cond:
            self.ended = True
            self.cond.notify_all()

    def wait(self, text: str, timeout: float) -> bool:
        with self.cond:
            return self.cond.wait_for(lambda: any(text in ln for ln in self.lines), timeout)

    @property
    def text(self) -> str:
        """Everything read so far; once the process has exited, everything it wrote (up to 5 s to drain)."""
        with self.cond:
            if self.proc.poll() is not None:
                self.cond.wait_for(lambda: self.ended, 5.0)
            return "".join(self.lines)


def step_result(step: int, x: float, yaw: float = 0.4, **fields):
    """A StepResult of episode 0 at `step`, the robot at (x, 0) heading `yaw`, 0.1 s a step."""
    from schemas.messages import StepResult

    obs = observation().model_copy(update={"pose": observation().pose.model_copy(update={"x": x, "yaw": yaw})})
    return StepResult(episode=0, step=step, observation=obs, reward=0.5 * step, terminated=False, truncated=False,
                      success=False, sim_time=0.1 * step, applied_linear=0.3, **fields)  # fmt: skip


def trajectory(robot: str, seq: int, task: int = 1, h: int = 5, source: str = "learned"):
    """A Trajectory of `h` random steps (drawn from `seq`), as an agent run's seq-th would be."""
    import numpy as np

    from schemas.messages import Trajectory

    rng = np.random.default_rng(seq)
    return Trajectory(
        robot=robot,
        episode=seq,
        seq=seq,
        task_index=task,
        policy_source=source,
        states=np.column_stack([rng.uniform(0.5, 3, h + 1), rng.uniform(-60, 60, h + 1)]),
        discrete_states=np.zeros((h + 1, 4), dtype=np.int64),
        actions=rng.normal(size=(h, 2)),
        action_indices=np.full(h, -1),
        rewards=rng.normal(size=h),
        terminated=False,
        truncated=True,
        success=False,
    )


def observation(d: float = 2.0, omega_deg: float = 30.0):
    """An observation of a target at distance d and bearing ω from a robot at the origin heading +x."""
    import math

    from schemas.messages import Observation, Point2D, Pose2D
    from services.environment.geometry import relative_geometry

    g = relative_geometry(0.0, 0.0, 0.0, d * math.cos(math.radians(omega_deg)), d * math.sin(math.radians(omega_deg)))
    d_bin, omega_bin, beta_bin, zeta_bin = g.bins(8)
    return Observation(
        d=g.d,
        omega_deg=g.omega_deg,
        beta_deg=g.beta_deg,
        zeta_deg=g.zeta_deg,
        d_bin=d_bin,
        omega_bin=omega_bin,
        beta_bin=beta_bin,
        zeta_bin=zeta_bin,
        pose=Pose2D(x=0.0, y=0.0),
        target=Point2D(x=d, y=0.0),
    )


def ros_bag(bag: Path, poses: list[tuple[float, float, float]], commands: list[tuple[float, float]],
             odom_type: str = "nav_msgs/msg/Odometry") -> Path:  # fmt: skip
    """A rosbag2 MCAP bag as a ROS 2 TurtleBot would record it (`ros2 bag record /cmd_vel /odom`), written by
    rosbags with Humble's types: an odometry message, then the command sent from that pose, at 10 Hz."""
    import math

    import numpy as np
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    humble, ns_per_s = get_typestore(Stores.ROS2_HUMBLE), 1_000_000_000
    t = humble.types

    def header(ns: int):
        stamp = t["builtin_interfaces/msg/Time"](sec=ns // ns_per_s, nanosec=ns % ns_per_s)
        return t["std_msgs/msg/Header"](stamp=stamp, frame_id="odom")

    def vec(x: float, y: float, z: float):
        return t["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)

    with Writer(bag, version=8, storage_plugin=StoragePlugin.MCAP) as w:
        c_odom = w.add_connection("/odom", odom_type, typestore=humble)
        c_cmd = w.add_connection("/cmd_vel", "geometry_msgs/msg/Twist", typestore=humble)
        for i, ((x, y, yaw), (v, omega)) in enumerate(zip(poses, commands, strict=True)):
            ns = (i + 1) * ns_per_s // 10
            if odom_type == "nav_msgs/msg/Odometry":
                pose = t["geometry_msgs/msg/Pose"](
                    position=t["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
                    orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2),
                                                                  w=math.cos(yaw / 2)))  # fmt: skip
                twist = t["geometry_msgs/msg/Twist"](linear=vec(v, 0.0, 0.0), angular=vec(0.0, 0.0, omega))
                odom = t["nav_msgs/msg/Odometry"](
                    header=header(ns),
                    child_frame_id="base_footprint",
                    pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
                    twist=t["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)),
                )
            else:
                odom = t[odom_type](data=f"{x},{y}")
            w.write(c_odom, ns, humble.serialize_cdr(odom, odom_type))
            cmd = t["geometry_msgs/msg/Twist"](linear=vec(v, 0.0, 0.0), angular=vec(0.0, 0.0, omega))
            w.write(c_cmd, ns + 1000, humble.serialize_cdr(cmd, "geometry_msgs/msg/Twist"))
    return next(bag.glob("*.mcap"))


def rrd_rows(path: Path) -> Counter:
    """Rows per entity path of a live view's .rrd, through rerun's own reader (a killed file reads to its
    last complete message). Needs the view extra."""
    from rerun.chunk import RrdReader

    rows: Counter = Counter()
    for chunk in RrdReader(path).stream():
        rows[chunk.entity_path] += chunk.num_rows
    return rows


def exploring_episode(task: int, z, ret: float, seq: int = 0, h: int = 3):
    """A continuous learned episode of `h` steps whose return is `ret` (its first reward), carrying the
    parameter perturbation z (`Trajectory.parameter_noise`): what a parameter-exploring learner learns from."""
    import numpy as np

    from schemas.messages import Trajectory

    return Trajectory(
        episode=seq, seq=seq, task_index=task, states=np.ones((h + 1, 2)), discrete_states=np.zeros((h + 1, 4), int),
        actions=np.zeros((h, 2)), action_indices=np.full(h, -1), rewards=np.r_[ret, np.zeros(h - 1)],
        readings=np.zeros((h + 1, 5)), terminated=False, truncated=True, success=False, parameter_noise=z,
    )  # fmt: skip
