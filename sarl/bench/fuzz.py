"""`sarl bench fuzz`: every service's memory under a long stream of hostile payloads.

The supervisor starts the router, world_control, the learner, a lockstep environment and an agent for
robot fz0, and a real-time environment for robot fz1. The agent runs one short curriculum first and then
idles (`--wait`), so nothing else moves while the services are measured. A client then sends `--count`
payloads (40,000 by default), round-robin over every key those services take messages or queries on (the
agent's: the environment's states, the learner's policies and receipts), each one of: random bytes, a
msgpack map of random fields, a valid message of that key's type with one field broken, a valid message
cut short, or 100 KiB of a valid-looking prefix. Then come `--large` rounds (40 by default) of two big
ones: a valid-looking Trajectory one step longer than the learner learns from (MAX_EPISODE_STEPS + 1, 8 MB,
within its schema's limit; the learner takes it and receipts it refused), and, round-robin over the keys,
a payload 1 MiB over its key's schema limit or an 8 MB msgpack array (two over 64 MiB first). Queries are
sent without waiting for their (error) replies, a few hundred in flight at most. The resident memory
(VmRSS) of each service process is read after the first 1,000 payloads, after the small ones and after
the big ones; target (issue 9, issue 25): each reading within 20 MiB of the first (the learner, which
journals and holds up to its byte cap waiting, 50 MiB: `GROWTH_TARGET`).

Last, `--long` (40) *valid* trajectories of the longest episode (MAX_EPISODE_STEPS steps, 8 MB each), each
on a task of its own, sent as fast as an agent's blocking publisher goes: the learner (which journals, as
under `sarl up`) learns from what its bounds admit and refuses the rest unread, busy, past its byte cap
(`sarl learner --max-held-mib`); target (issue 37): its memory within 50 MiB of the first reading. Every
service must still answer its status query afterwards.
"""

from __future__ import annotations

import collections
import io
import tempfile
import textwrap
import threading
import time
from pathlib import Path

import msgpack
import numpy as np
import zenoh

from deploy.supervisor import Supervisor
from sarl.bench.options import FuzzOptions
from schemas import keys, messages
from schemas.codec import encode
from schemas.messages import (
    MAX_EPISODE_STEPS,
    Action,
    LearnerCommand,
    LearnerStatus,
    ResetRequest,
    ServiceStatus,
    TaskRequest,
    TaskSpec,
    Trajectory,
    TrajectoryAck,
    Twist,
    Vector3,
)
from services.queries import QueryError, query
from services.session import free_port

ROBOT, REALTIME_ROBOT = "fz0", "fz1"
#: The service instances measured, as the supervisor names them.
SERVICES = (f"environment/{ROBOT}", f"environment/{REALTIME_ROBOT}", "world_control", "learner", f"agent/{ROBOT}")
#: Each service's growth target, MiB (issues 9, 25): 20; the learner, which journals every trajectory it
#: takes (as under `sarl up`) and holds up to its byte cap of them waiting (16 MiB), 50 (issue 37).
GROWTH_TARGET = {**dict.fromkeys(SERVICES, 20.0), "learner": 50.0}


def _service_args() -> tuple[tuple[str, ...], dict[str, list[str]]]:
    """The supervisor's skip and extra arguments: fz1's environment in real time and no agent for it; fz0's
    agent on one episode per paper task, then alive and idle."""
    extra = {f"environment/{REALTIME_ROBOT}": ["--mode", "realtime"],
             f"agent/{ROBOT}": ["--episodes", "1", "--user-episodes", "0", "--wait"]}  # fmt: skip
    return (f"agent/{REALTIME_ROBOT}",), extra


def _step_result() -> bytes:
    """A real StepResult of robot fz0 (an in-process reset), as the agent would hear it."""
    from services.environment.config import EnvConfig
    from services.environment.core import RescueEnvCore
    from services.environment.lockstep import LockstepEnv
    from services.world_control.tasks import paper_task

    env = LockstepEnv(RescueEnvCore(EnvConfig(), paper_task(1)), ROBOT)
    try:
        return encode(env.reset(ResetRequest(robot=ROBOT, episode=0, seed=1)))
    finally:
        env.core.close()


def _samples() -> dict[str, tuple[str, bytes, str]]:
    """Per target key: (pub or query, a valid payload of its type to break, the instance that takes it)."""
    from services.learner.core import LearnerCore

    env, realtime, agent = f"environment/{ROBOT}", f"environment/{REALTIME_ROBOT}", f"agent/{ROBOT}"
    h = 3
    traj = Trajectory(
        robot=ROBOT,
        episode=0,
        seq=0,
        task_index=1,
        states=np.zeros((h + 1, 2)),
        discrete_states=np.zeros((h + 1, 4), dtype=np.int64),
        actions=np.zeros((h, 2)),
        action_indices=np.full(h, -1),
        rewards=np.zeros(h),
        terminated=False,
        truncated=True,
        success=False,
    )
    twist = encode(Twist(linear=Vector3(x=0.1), angular=Vector3()))
    action = encode(Action(robot=ROBOT, episode=0, step=0, linear=0.1, angular=0.0))
    realtime_reset = encode(ResetRequest(robot=REALTIME_ROBOT, episode=1, seed=1))
    task = encode(TaskSpec(index=1, name="t", mu1=1.0, mu2=1.0))
    ack = TrajectoryAck(robot=ROBOT, run="fuzz", applied_through=3, seqs=(5,))
    return {
        keys.env_action(ROBOT): ("pub", action, env),
        keys.env_cmd_vel(ROBOT): ("pub", twist, env),
        keys.agent_trajectory(ROBOT): ("pub", encode(traj), "learner"),
        keys.env_reset(ROBOT): ("query", encode(ResetRequest(robot=ROBOT, episode=1, seed=1)), env),
        keys.env_task(ROBOT): ("query", task, env),
        keys.world_task(ROBOT): ("query", encode(TaskRequest(index=1, robot=ROBOT, apply=False)), "world_control"),
        keys.LEARNER_CONTROL: ("query", encode(LearnerCommand(command="status")), "learner"),
        keys.learner_policy_query(1): ("query", b"", "learner"),
        keys.env_state(ROBOT): ("pub", _step_result(), agent),
        keys.learner_policy("reinforce", 1): ("pub", encode(LearnerCore("reinforce").policy(1)), agent),
        keys.learner_ack(ROBOT): ("pub", encode(ack), agent),
        keys.env_cmd_vel(REALTIME_ROBOT): ("pub", twist, realtime),
        keys.env_reset(REALTIME_ROBOT): ("query", realtime_reset, realtime),
        keys.env_task(REALTIME_ROBOT): ("query", task, realtime),
    }


def hostile(valid: bytes, rng: np.random.Generator) -> bytes:
    """One hostile variant of `valid`: random bytes, a random map, a broken field, a cut, or a big prefix."""
    kind = int(rng.integers(5))
    if kind == 0:
        return rng.bytes(int(rng.integers(0, 2048)))
    if kind == 1:
        return msgpack.packb({f"f{int(rng.integers(1000))}": rng.bytes(8) for _ in range(int(rng.integers(1, 20)))})
    if kind == 2 and valid:
        fields = msgpack.unpackb(valid)
        if isinstance(fields, dict) and fields:
            name = list(fields)[int(rng.integers(len(fields)))]
            fields[name] = [None, -1, 2**63, "x" * 300, 1e308, {"a": 1}][int(rng.integers(6))]
            return msgpack.packb(fields)
    if kind == 3 and len(valid) > 1:
        return valid[: int(rng.integers(1, len(valid)))]
    return valid + rng.bytes(100 * 1024)


MiB = 1024 * 1024


def _model_of(key: str):
    """The message model a key carries (what its subscriber or queryable decodes)."""
    spec = next(k for k in keys.KEY_SPACE if zenoh.KeyExpr(k.selector()).intersects(zenoh.KeyExpr(key)))
    return getattr(messages, spec.request, None)


def long_trajectory(h: int, task: int, seq: int, rng: np.random.Generator) -> Trajectory:
    """A valid trajectory of `h` steps (8 MB at MAX_EPISODE_STEPS), seq `seq` of robot fz0 on `task`."""
    return Trajectory(robot=ROBOT, episode=seq, seq=seq, task_index=task,
                      states=np.column_stack([rng.uniform(0.5, 3.0, h + 1), rng.uniform(-60.0, 60.0, h + 1)]),
                      discrete_states=np.zeros((h + 1, 4), dtype=np.int64), actions=rng.normal(size=(h, 2)),
                      action_indices=np.full(h, -1), rewards=rng.normal(size=h), terminated=False,
                      truncated=True, success=False)  # fmt: skip


def large_payloads(targets: list[tuple[str, tuple[str, bytes]]], count: int, rng: np.random.Generator):
    """(key, how, payload, kind) x 2 `count`: a too-long trajectory for the learner, then a big payload for
    the next key in turn (module docstring)."""
    long = long_trajectory(MAX_EPISODE_STEPS + 1, 1, 1, rng)
    array = msgpack.packb({"robot": ROBOT, "states": list(range(1_000_000))})  # 1e6 ints: ~5 MB, 8 MB in Python
    trajectory = keys.agent_trajectory(ROBOT)
    for i in range(count):
        yield trajectory, "pub", encode(long.model_copy(update={"seq": 1 + i})), "8 MB trajectory"  # each new
        key, (how, _, _) = targets[i % len(targets)]
        model = _model_of(key)
        limit = model.max_bytes if model is not None else 64 * 1024
        if i < 2:
            yield key, how, rng.bytes(65 * MiB), "over 64 MiB"
        elif i % 2:
            yield key, how, rng.bytes(limit + MiB), "over its limit"
        else:
            yield key, how, array, "8 MB array"


class Insider:
    """`--as-identity`: the services under the secure profile (throw-away secrets for robot fz0), and the
    payloads sent by a client authenticated as that identity, on the keys the topology lets it publish
    or query (the router drops the rest, so only those reach a service)."""

    def __init__(self, identity: str, port: int):
        from deploy.certs import make_material
        from deploy.secure import SecureProfile, identities
        from schemas.topology import default_topology

        topology = default_topology()
        owner = topology.identity_owner(identity)
        known = identities(topology, (ROBOT, REALTIME_ROBOT))
        if owner is None or identity not in known:
            raise ValueError(f"--as-identity: unknown identity {identity!r} (one of {', '.join(known)})")
        spec, robot = owner
        self.identity, self.allowed = identity, spec.allowed(robot)
        self._tmp = tempfile.TemporaryDirectory(prefix="sarl-fuzz-")
        secrets = Path(self._tmp.name) / "secrets"
        make_material(secrets, known)
        self.endpoint = f"tls/127.0.0.1:{port}"
        self.profile = SecureProfile(secrets, (self.endpoint,))
        self._session = None

    def mine(self, targets: list) -> list:
        """The targets this identity may send on; ValueError when there is none."""
        ok = {"pub": self.allowed["publishes"], "query": self.allowed["queries"]}
        mine = [(key, (how, v, who)) for key, (how, v, who) in targets
                if any(zenoh.KeyExpr(e).includes(zenoh.KeyExpr(key)) for e in ok[how])]  # fmt: skip
        if not mine:
            raise ValueError(f"--as-identity {self.identity}: it may send nothing the fuzzed services take")
        return mine

    def session(self):
        from services.session import SessionConfig, open_session, read_credentials

        user, password = read_credentials(self.profile.credentials(self.identity))
        cfg = SessionConfig(connect=(self.endpoint,), user=user, password=password, tls_ca=str(self.profile.ca))
        self._session = open_session(cfg)
        return self._session

    def close(self) -> None:
        if self._session is not None:
            self._session.close()
        self._tmp.cleanup()


def _wait_for(log: io.StringIO, text: str, timeout: float) -> None:
    """Until the supervisor's log holds `text`; RuntimeError naming it after `timeout` s."""
    deadline = time.monotonic() + timeout
    while text not in log.getvalue():
        if time.monotonic() > deadline:
            raise RuntimeError(f"fuzz: no {text!r} in the services' output within {timeout:.0f} s")
        time.sleep(0.2)


def _rss_mib(pid: int, field: str = "VmRSS") -> float:
    """Resident memory of a process, MiB (`VmHWM`: its peak so far)."""
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith(f"{field}:"):
                return int(line.split()[1]) / 1024
    raise RuntimeError(f"no {field} for pid {pid}")


def run(
    count: int = FuzzOptions.count,
    large: int = FuzzOptions.large,
    long: int = FuzzOptions.long,
    as_identity: str | None = FuzzOptions.as_identity,
    first: int = 1_000,
    seed: int = 0,
    in_flight: int = 200,
) -> dict:
    port, log = free_port(), io.StringIO()
    rng = np.random.default_rng(seed)
    targets = list(_samples().items())
    insider = Insider(as_identity, port) if as_identity else None
    if insider is not None:
        targets = insider.mine(targets)
    listen = (insider.endpoint,) if insider else (f"tcp/127.0.0.1:{port}",)
    skip, extra = _service_args()
    state = tempfile.TemporaryDirectory(prefix="sarl-fuzz-")  # the learner journals there, as under sarl up
    extra["learner"] = ["--checkpoint-dir", str(Path(state.name) / "learner")]
    sup = Supervisor(robots=(ROBOT, REALTIME_ROBOT), listen=listen, skip=skip, extra_args=extra, out=log,
                     secure=insider.profile if insider else None)  # fmt: skip
    pending = threading.BoundedSemaphore(in_flight)
    rss: dict[str, dict[str, float]] = {}
    kinds: collections.Counter[str] = collections.Counter()
    t0 = time.monotonic()
    try:
        sup.start()
        session = insider.session() if insider else sup.router  # who sends; the router's own session reads
        pids = {c.name: c.proc.pid for c in sup.children}
        _wait_for(log, "curriculum done", 120.0)  # the agent idles from here on
        # the trajectory key blocks as an agent's publisher does: a too-long trajectory the sender's own transport
        # dropped under load would never reach the learner's count (1 of 3 once, under make test)
        control = {keys.agent_trajectory(ROBOT): zenoh.CongestionControl.BLOCK}
        publishers = {key: session.declare_publisher(key, congestion_control=control.get(key, DROP))
                      for key, (how, _, _) in targets if how == "pub"}  # fmt: skip

        def done(_reply=None) -> None:
            pending.release()

        def send(key: str, how: str, payload: bytes) -> None:
            if how == "pub":
                publishers[key].put(payload)
            else:
                pending.acquire()
                session.get(key, handler=zenoh.handlers.Callback(lambda _r: None, done), payload=payload, timeout=5.0)

        def settle() -> None:
            for _ in range(in_flight):  # every query answered (or timed out)
                pending.acquire()
            time.sleep(1.0)
            for _ in range(in_flight):
                pending.release()

        for i in range(count):
            if i == first:
                time.sleep(1.0)  # let the first 1,000 be handled before the first reading
                rss["after_first"] = {s: _rss_mib(pids[s]) for s in SERVICES}
            key, (how, valid, _) = targets[i % len(targets)]
            send(key, how, hostile(valid, rng))
        settle()
        rss["after_small"] = {s: _rss_mib(pids[s]) for s in SERVICES}
        for key, how, payload, kind in large_payloads(targets, large, rng):
            if how == "pub" and key not in publishers:
                continue  # an insider that may not publish trajectories
            kinds[kind] += 1
            send(key, how, payload)
            time.sleep(0.05)  # a flood, not one burst that zenoh's drop policy would thin out before it lands
        settle()
        rss["end"] = {s: _rss_mib(pids[s]) for s in SERVICES}
        rss["peak"] = {s: _rss_mib(pids[s], "VmHWM") for s in SERVICES}
        learner_drops = _learner_drops(sup.router, kinds["8 MB trajectory"])
        if keys.agent_trajectory(ROBOT) in publishers and long:
            rss["after_long"] = _valid_long(session, sup.router, long, rng) | {"before": rss["end"]["learner"]}
            rss["after_long"]["learner"] = _rss_mib(pids["learner"])
        answering, causes = {}, {}
        for s in SERVICES:
            service, _, instance = s.partition("/")
            try:
                status = query(sup.router, keys.service_status(service, instance or "0"), None, ServiceStatus, 5.0)
                answering[s] = sum(status.dropped.values())
                causes[s] = dict(status.dropped)
            except QueryError:
                answering[s] = -1
        restarts = {c.name: c.restarts for c in sup.children}
    finally:
        if insider is not None:
            insider.close()
        sup.stop()
        state.cleanup()
    after_long = rss.get("after_long", {})
    return {
        "as_identity": as_identity,
        "keys": [key for key, _ in targets],
        "reached": sorted({who for _, (_, _, who) in targets}),
        "payloads": count,
        "large": large,
        "seconds": time.monotonic() - t0,
        "rss_mib": rss,
        "growth_mib": {s: max(rss[r][s] for r in ("after_small", "end")) - rss["after_first"][s] for s in SERVICES},
        "drops_counted": answering,
        "drops_by_cause": causes,
        # the too-long ones, before the valid long ones: taken and receipted refused, or refused unread (busy)
        "refused_trajectories": learner_drops.get("refused trajectory", 0),
        "busy_before_long": learner_drops.get("over the byte cap", 0),
        "long": {
            "sent": long if after_long else 0,
            "taken": after_long.get("taken", 0),
            "refused_busy": causes.get("learner", {}).get("over the byte cap", 0)
            - learner_drops.get("over the byte cap", 0),
            "refused_bounds": causes.get("learner", {}).get("refused trajectory", 0)
            - learner_drops.get("refused trajectory", 0),
            "learner_growth_mib": after_long["learner"] - rss["after_first"]["learner"] if after_long else None,
        },
        "large_by_kind": dict(kinds),
        "restarts": restarts,
    }


DROP = zenoh.CongestionControl.DROP  # (zenoh's default for a publisher)


def _learner_drops(reader, too_long: int, timeout: float = 60.0) -> dict[str, int]:
    """The learner's drops once it has accounted for the `too_long` trajectories sent (each refused after
    it was read, or unread when busy), or as they stand after `timeout` s: it journals each before its
    receipt, so the last may still be on its way to disk when the queries are all answered."""
    deadline = time.monotonic() + timeout
    while True:
        dropped = query(reader, keys.service_status("learner", "0"), None, ServiceStatus, 5.0).dropped
        if dropped.get("refused trajectory", 0) + dropped.get("over the byte cap", 0) >= too_long:
            return dropped
        if time.monotonic() > deadline:
            return dropped
        time.sleep(0.2)  # polling its count: a drop publishes no event


def _valid_long(session, reader, n: int, rng: np.random.Generator) -> dict:
    """Send `n` valid trajectories of MAX_EPISODE_STEPS steps, each on a task of its own, blocking as an
    agent's publisher does; wait until the learner has worked them off. {"taken": how many it took}."""
    before = query(reader, keys.LEARNER_CONTROL, LearnerCommand(command="status"), LearnerStatus, 30.0)
    put = session.declare_publisher(keys.agent_trajectory(ROBOT), congestion_control=zenoh.CongestionControl.BLOCK)
    for i in range(n):
        put.put(encode(long_trajectory(MAX_EPISODE_STEPS, 10_000 + i, 1_000_000 + i, rng)))
    put.undeclare()
    deadline, last = time.monotonic() + 120.0, -1
    while time.monotonic() < deadline:  # settled: two status readings 2 s apart that agree
        status = query(reader, keys.LEARNER_CONTROL, LearnerCommand(command="status"), LearnerStatus, 30.0)
        if status.trajectories_consumed == last:
            break
        last = status.trajectories_consumed
        time.sleep(2.0)
    return {"taken": last - before.trajectories_consumed}


def report(f: dict) -> str:
    """The figures, within 100 columns."""
    big = ", ".join(f"{n} {kind}" for kind, n in f["large_by_kind"].items())
    who = f" as {f['as_identity']} (secure profile) on {', '.join(f['keys'])}" if f["as_identity"] else ""
    lines = [
        f"fuzz{who}: {f['payloads']} hostile payloads, then {sum(f['large_by_kind'].values())} big ones ({big}), "
        f"in {f['seconds']:.0f} s",
        f"  the learner refused {f['refused_trajectories']} too-long trajectories (taken, receipted, not learned "
        f"from) and {f['busy_before_long']} unread (busy)",
        "  resident memory, MiB:",
    ]
    for s, growth in f["growth_mib"].items():
        mib = f["rss_mib"]
        lines.append(
            f"  {s:15s} after 1,000: {mib['after_first'][s]:.1f}  small: {mib['after_small'][s]:.1f}  "
            f"big: {mib['end'][s]:.1f}  peak {mib['peak'][s]:.0f}"
        )
        lines.append(
            f"  {'':15s} growth {growth:+.1f} (target <= {GROWTH_TARGET[s]:.0f})  drops {f['drops_counted'][s]}  "
            f"restarts {f['restarts'].get(s, 0)}"
        )
    if (long := f["long"])["sent"]:
        lines.append(
            f"  {long['sent']} valid trajectories of {MAX_EPISODE_STEPS:,} steps on tasks of their own: the learner "
            f"took {long['taken']}, refused {long['refused_bounds']} over its bounds and {long['refused_busy']} unread "
            f"(busy, past its byte cap); its memory "
            f"{long['learner_growth_mib']:+.1f} MiB over the first reading (target <= 50)"
        )
    return "\n".join(textwrap.fill(ln, 100, subsequent_indent="    ") for ln in lines)
