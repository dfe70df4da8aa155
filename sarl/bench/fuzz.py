"""`sarl bench fuzz`: every service's memory under a long stream of hostile payloads.

The supervisor starts the router, an environment, world_control and the learner (no agent, so nothing
else moves); a client then sends `--count` payloads (40,000 by default), round-robin over every key those
services take messages or queries on, each one of: random bytes, a msgpack map of random fields, a valid
message of that key's type with one field broken, a valid message cut short, or 100 KiB of a valid-looking
prefix. Queries are sent without waiting for their (error) replies, a few hundred in flight at most. The
resident memory (VmRSS) of each service process is read after the first 1,000 payloads and at the end;
target (issue 9): the end within 20 MiB of the first reading. Every service must still answer its status
query afterwards.
"""

from __future__ import annotations

import io
import threading
import time

import msgpack
import numpy as np
import zenoh

from deploy.supervisor import Supervisor
from sarl.bench.options import FuzzOptions
from schemas import keys
from schemas.codec import encode
from schemas.messages import (
    Action,
    LearnerCommand,
    ResetRequest,
    ServiceStatus,
    TaskRequest,
    TaskSpec,
    Trajectory,
    Twist,
    Vector3,
)
from services.queries import QueryError, query
from services.session import free_port

ROBOT = "fz0"
SERVICES = ("environment", "world_control", "learner")


def _samples() -> dict[str, tuple[str, bytes]]:
    """Per target key: (pub or query, a valid payload of its type) to break."""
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
    return {
        keys.env_action(ROBOT): ("pub", encode(Action(robot=ROBOT, episode=0, step=0, linear=0.1, angular=0.0))),
        keys.env_cmd_vel(ROBOT): ("pub", encode(Twist(linear=Vector3(x=0.1), angular=Vector3()))),
        keys.agent_trajectory(ROBOT): ("pub", encode(traj)),
        keys.env_reset(ROBOT): ("query", encode(ResetRequest(robot=ROBOT, episode=1, seed=1))),
        keys.env_task(ROBOT): ("query", encode(TaskSpec(index=1, name="t", mu1=1.0, mu2=1.0))),
        keys.world_task(ROBOT): ("query", encode(TaskRequest(index=1, robot=ROBOT, apply=False))),
        keys.LEARNER_CONTROL: ("query", encode(LearnerCommand(command="status"))),
        keys.learner_policy_query(1): ("query", b""),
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


def _rss_mib(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    raise RuntimeError(f"no VmRSS for pid {pid}")


def run(count: int = FuzzOptions.count, first: int = 1_000, seed: int = 0, in_flight: int = 200) -> dict:
    port, log = free_port(), io.StringIO()
    sup = Supervisor(robots=(ROBOT,), listen=(f"tcp/127.0.0.1:{port}",), skip=("agent",), out=log)
    rng = np.random.default_rng(seed)
    targets = list(_samples().items())
    pending = threading.BoundedSemaphore(in_flight)
    rss: dict[str, dict[str, float]] = {}
    t0 = time.monotonic()
    try:
        sup.start()
        session = sup.router
        pids = {c.service: c.proc.pid for c in sup.children}
        publishers = {key: session.declare_publisher(key) for key, (how, _) in targets if how == "pub"}

        def done(_reply=None) -> None:
            pending.release()

        for i in range(count):
            if i == first:
                time.sleep(1.0)  # let the first 1,000 be handled before the first reading
                rss["after_first"] = {s: _rss_mib(pids[s]) for s in SERVICES}
            key, (how, valid) = targets[i % len(targets)]
            payload = hostile(valid, rng)
            if how == "pub":
                publishers[key].put(payload)
            else:
                pending.acquire()
                session.get(key, handler=zenoh.handlers.Callback(lambda _r: None, done), payload=payload, timeout=5.0)
        for _ in range(in_flight):  # every query answered (or timed out)
            pending.acquire()
        time.sleep(1.0)
        rss["end"] = {s: _rss_mib(pids[s]) for s in SERVICES}
        answering = {}
        for s in SERVICES:
            instance = ROBOT if s == "environment" else "0"
            try:
                status = query(session, keys.service_status(s, instance), None, ServiceStatus, 5.0)
                answering[s] = sum(status.dropped.values())
            except QueryError:
                answering[s] = -1
        restarts = {c.name: c.restarts for c in sup.children}
    finally:
        sup.stop()
    return {
        "payloads": count,
        "seconds": time.monotonic() - t0,
        "rss_mib": rss,
        "growth_mib": {s: rss["end"][s] - rss["after_first"][s] for s in SERVICES},
        "drops_counted": answering,
        "restarts": restarts,
    }


def report(f: dict) -> str:
    lines = [f"fuzz: {f['payloads']} hostile payloads in {f['seconds']:.0f} s (resident memory, MiB)"]
    for s, growth in f["growth_mib"].items():
        lines.append(
            f"  {s:14s} after 1,000: {f['rss_mib']['after_first'][s]:.1f}  end: {f['rss_mib']['end'][s]:.1f}  "
            f"growth {growth:+.1f} (target <= 20)  drops counted {f['drops_counted'][s]}  "
            f"restarts {f['restarts'].get(s, 0)}"
        )
    return "\n".join(lines)
