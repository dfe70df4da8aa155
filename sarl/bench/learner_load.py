"""`sarl bench learner-load`: how many robots one learner service can serve.

Recorded 200-step trajectories (continuous for the PG learners, discrete for Q-learning; recorded once,
in process, from a wandering policy that never reaches the target, so every one is full length) are
replayed at a real learner service over zenoh as fast as it takes them: each carries a fresh sequence
number and one of five tasks in turn. The figure is trajectories consumed per second, from the first
publication until the learner's own status counts them all; it includes decoding, learning and
publishing every changed policy. Beside it, in this process, the same trajectories through the learner's
core alone (`LearnerCore.consume`, no network) and through decoding alone, which says where the time goes.
While the learner works the backlog off, status queries are asked back to back: their latency (p50, p99,
max) says whether an operator is answered under load (a swap or a checkpoint queues the same way), and a
reply slower than 5 s is counted unanswered rather than ending the bench.

A robot at 10 Hz with 200-step episodes sends one trajectory every 20 s, so one learner serves
(trajectories/s) x 20 robots.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np
import zenoh

from sarl.bench.options import LearnerLoadOptions
from schemas import keys
from schemas.codec import decode, encode
from schemas.messages import ALGORITHM_NAMES, LearnerCommand, LearnerStatus, Trajectory
from services.agent.rollout import EpisodeTag, rollout
from services.environment.config import EnvConfig
from services.environment.core import RescueEnvCore
from services.environment.lockstep import LockstepEnv
from services.learner.core import LearnerCore
from services.policies import GaussianLinearPolicy, GreedyQPolicy, PQMixPolicy
from services.queries import QueryError
from services.runtime import ServiceRuntime
from services.session import SessionConfig, free_port, open_session
from services.world_control.tasks import paper_task

EPISODE_STEPS = 200
CONTROL_HZ = 10.0
TASKS = 5
STATUS_TIMEOUT_S = 5.0  # a status slower than this is counted unanswered, and the bench goes on


def record(n: int, mode: str, seed: int = 0) -> list[Trajectory]:
    """`n` full-length trajectories of a wandering policy (θ = 0 with wide noise, or random F/L/R)."""
    env = LockstepEnv(RescueEnvCore(EnvConfig(max_discrete_steps=EPISODE_STEPS), paper_task(1)), "bench")
    wander = (
        GaussianLinearPolicy(np.zeros((2, 2)), np.array([0.3, 0.6]))
        if mode == "continuous"
        else PQMixPolicy(GreedyQPolicy.empty(), None, p=1.0, q=0.0)
    )
    rng = np.random.default_rng(seed)
    out: list[Trajectory] = []
    try:
        while len(out) < n:
            t = rollout(env, wander, rng, EpisodeTag(robot="bench"), int(rng.integers(2**62)), EPISODE_STEPS)
            if t.horizon == EPISODE_STEPS:
                out.append(t)
    finally:
        env.core.close()
    return out


def _stream(recorded: list[Trajectory], count: int) -> list[bytes]:
    """`count` encoded trajectories: the recordings in turn, seq 0, 1, 2, ..., tasks 1-5 in turn, each
    marked as run with a policy newer than any the learner publishes in the run, so that the on-policy
    learners learn from every one instead of skipping it as stale (core.py)."""
    newest = {"policy_version": 2 * count + TASKS}
    return [
        encode(
            recorded[i % len(recorded)].model_copy(
                update={"seq": i, "episode": i, "task_index": 1 + i % TASKS, **newest}
            )
        )
        for i in range(count)
    ]


def in_process(algorithm: str, payloads: list[bytes]) -> dict[str, float]:
    """Seconds per trajectory spent decoding, and decoding plus the core's consume, in this process."""
    t0 = time.perf_counter()
    trajectories = [decode(Trajectory, p) for p in payloads]
    t1 = time.perf_counter()
    core = LearnerCore(algorithm)
    for t in trajectories:
        core.consume(t)
    t2 = time.perf_counter()
    n = len(payloads)
    return {"decode_s": (t1 - t0) / n, "consume_s": (t2 - t1) / n, "stale": core.stale}


def over_zenoh(algorithm: str, payloads: list[bytes], timeout: float = 300.0) -> tuple[float, list[float], int]:
    """(trajectories/s a learner service process consumes when `payloads` are published at it, the
    latency in s of each status query asked while it works the backlog off, how many went unanswered
    within STATUS_TIMEOUT_S: counted, not raised)."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(SessionConfig(mode="router", connect=(), listen=(ep,)))
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.learner", "--algorithm", algorithm],
        env={**os.environ, "SARL_ZENOH_CONNECT": ep},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        with ServiceRuntime("operator", "0", SessionConfig(connect=(ep,)), handle_signals=False) as rt:
            session = rt.session
            assert session is not None
            deadline = time.monotonic() + 30
            while not list(session.liveliness().get(keys.alive("learner", "0"), timeout=1)):
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise RuntimeError("learner service did not start")

            latencies, unanswered = [], [0]

            def consumed() -> int:
                """The learner's count, -1 when it did not answer in time; each answer's latency noted."""
                asked = time.perf_counter()
                try:
                    status = rt.query(keys.LEARNER_CONTROL, LearnerCommand(command="status"), LearnerStatus,
                                      STATUS_TIMEOUT_S)  # fmt: skip
                except QueryError:
                    unanswered[0] += 1
                    latencies.append(time.perf_counter() - asked)
                    return -1
                latencies.append(time.perf_counter() - asked)
                return status.trajectories_consumed

            # an agent's publisher: trajectories must not be dropped, so congestion blocks
            pub = session.declare_publisher(
                keys.agent_trajectory("bench"), congestion_control=zenoh.CongestionControl.BLOCK
            )
            t0 = time.perf_counter()
            for p in payloads:
                pub.put(p)
            end = time.monotonic() + timeout
            while (n := consumed()) < len(payloads):
                if time.monotonic() > end:
                    raise RuntimeError(f"{algorithm}: only {n} of {len(payloads)} consumed in {timeout:.0f} s")
                time.sleep(0.02)  # polling the learner's own count, with a deadline
            elapsed = time.perf_counter() - t0
            pub.undeclare()
            return len(payloads) / elapsed, latencies, unanswered[0]
    finally:
        proc.terminate()
        proc.wait(timeout=30)
        router.close()


def run(count: int = LearnerLoadOptions.count, recorded: int = 40) -> dict:
    """Every figure of the benchmark, as a JSON-ready dict."""
    recordings = {"continuous": record(recorded, "continuous"), "discrete": record(recorded, "discrete", seed=1)}
    out: dict = {"trajectories": count, "episode_steps": EPISODE_STEPS, "tasks": TASKS, "algorithms": {}}
    for algorithm in ALGORITHM_NAMES:
        payloads = _stream(recordings["discrete" if algorithm == "q-learning" else "continuous"], count)
        rate, latencies, unanswered = over_zenoh(algorithm, payloads)
        local = in_process(algorithm, payloads)
        out["algorithms"][algorithm] = {
            "trajectories_per_s": rate,
            "status_queries": len(latencies),
            "status_p50_s": float(np.percentile(latencies, 50)),
            "status_p99_s": float(np.percentile(latencies, 99)),
            "status_max_s": max(latencies),
            "status_unanswered": unanswered,
            "robots_served": rate * EPISODE_STEPS / CONTROL_HZ,
            "payload_bytes": len(payloads[0]),
            "in_process_decode_ms": local["decode_s"] * 1e3,
            "in_process_consume_ms": local["consume_s"] * 1e3,
            "in_process_trajectories_per_s": 1.0 / (local["decode_s"] + local["consume_s"]),
            "in_process_stale": local["stale"],
        }
    out["min_robots_served"] = min(a["robots_served"] for a in out["algorithms"].values())
    out["worst_status_p99_s"] = max(a["status_p99_s"] for a in out["algorithms"].values())
    return out


def report(f: dict) -> str:
    lines = [
        f"sarl bench learner-load: {f['trajectories']} recorded {f['episode_steps']}-step trajectories replayed at one "
        f"learner service ({f['tasks']} tasks in turn)",
        "  algorithm     traj/s   robots at 10 Hz   payload   in process: decode + consume ms (traj/s)",
    ]
    for name, a in f["algorithms"].items():
        rate, robots, kib = a["trajectories_per_s"], a["robots_served"], a["payload_bytes"] / 1024
        local = f"{a['in_process_decode_ms']:.2f} + {a['in_process_consume_ms']:.2f}"
        local += f" ({a['in_process_trajectories_per_s']:.0f})"
        lines.append(f"  {name:<11} {rate:8.0f}   {robots:15.0f}   {kib:5.1f} KiB   {local}")
    lines.append("  status while it works the backlog off: p50 | p99 | max ms (unanswered of asked)")
    for name, a in f["algorithms"].items():
        control = f"{1e3 * a['status_p50_s']:.0f} | {1e3 * a['status_p99_s']:.0f} | {1e3 * a['status_max_s']:.0f}"
        lines.append(f"  {name:<11} {control:>17}   ({a['status_unanswered']} of {a['status_queries']})")
    lines.append(f"  fewest robots one learner serves: {f['min_robots_served']:.0f}   (goal >= 100 for each algorithm)")
    lines.append(f"  worst status p99: {1e3 * f['worst_status_p99_s']:.0f} ms   (goal < 1000)")
    return "\n".join(lines)
