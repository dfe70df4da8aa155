"""`sarl bench transport`: what the distributed shape costs, measured side by side in one run.

1. Control steps/s of the agent-environment loop: the agent's own episode loop (`AgentService`) in this
   process talking over zenoh (through a router) to the environment service in another process, against
   the same policy driving `RescueEnvCore` in-process; interleaved rounds, same policy (π_u with noise).
2. Trajectories/s into one learner from 1 and from 2 agent+environment pairs (robots tb0, tb1) under the
   supervisor, counted by the learner over a fixed window after warm-up.
3. Supervisor cold start: router up to every service's liveliness token seen.
4. A bare zenoh echo through the router, back-to-back and after 1 ms of quiet: the floor under (1).
"""

from __future__ import annotations

import io
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from deploy.supervisor import Supervisor
from sarl.bench.stats import interleaved, median, rate
from schemas import keys
from schemas.messages import LearnerCommand, LearnerStatus
from services.agent.curriculum import Curriculum, Stage
from services.agent.rollout import run_continuous
from services.agent.service import AgentService
from services.environment.core import RescueEnvCore
from services.learner.features import THETA_USER
from services.learner.reinforce import GaussianPolicy
from services.runtime import ServiceRuntime, query
from services.session import SessionConfig, open_session
from services.world_control.tasks import paper_task


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _user_curriculum(episodes: int) -> Curriculum:
    return Curriculum(
        stages=(Stage(tasks=(1,), episodes_per_task=episodes, policy="user"),), seed=3, default_algorithm="reinforce"
    )


def loop_rates(steps: int, rounds: int) -> dict[str, list[float]]:
    port = _free_port()
    ep = f"tcp/127.0.0.1:{port}"
    router = open_session(SessionConfig(mode="router", connect=(), listen=(ep,)))
    env = subprocess.Popen(
        [sys.executable, "-m", "sarl.cli", "environment", "--robot", "bench"],
        env={**os.environ, "SARL_ZENOH_CONNECT": ep},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    core = RescueEnvCore(task=paper_task(1))
    try:
        with ServiceRuntime("bench-agent", "0", SessionConfig(connect=(ep,)), handle_signals=False) as rt:
            deadline = time.monotonic() + 30
            while not list(rt.session.liveliness().get(keys.alive("environment", "bench"), timeout=1)):
                if time.monotonic() > deadline:
                    raise RuntimeError("environment service did not start")
            agent = AgentService(rt, "bench", _user_curriculum(10**6))
            stage = agent.curriculum.stages[0]
            policy = GaussianPolicy(THETA_USER, np.array([0.15, 0.3]))
            rng, env_rng = np.random.default_rng(0), np.random.default_rng(1)

            def over_zenoh() -> float:
                start, t0 = agent.steps_done, time.perf_counter()
                while agent.steps_done - start < steps:
                    agent.run_episode(1, stage, 0)
                return rate(agent.steps_done - start, time.perf_counter() - t0)

            def in_process() -> float:
                done, t0 = 0, time.perf_counter()
                while done < steps:
                    done += run_continuous(core, lambda s: policy.sample(s, rng), env_rng, 1).steps
                return rate(done, time.perf_counter() - t0)

            over_zenoh()  # warm-up: imports, first queries
            return interleaved(rounds, {"in_process": in_process, "zenoh": over_zenoh})
    finally:
        core.close()
        env.terminate()
        env.wait(timeout=20)
        router.close()


def echo_round_trips(n: int = 300) -> dict[str, float]:
    """Bare zenoh round trips through a router to another process: back-to-back and after 1 ms of idle."""
    from sarl.bench.echo import round_trips

    port = _free_port()
    ep = f"tcp/127.0.0.1:{port}"
    router = open_session(SessionConfig(mode="router", connect=(), listen=(ep,)))
    out = {}
    try:
        with open_session(SessionConfig(connect=(ep,))) as session:
            for label, idle in (("back_to_back", 0.0), ("after_1ms_idle", 0.001)):
                echo = subprocess.Popen(
                    [sys.executable, "-m", "sarl.bench.echo", ep], stdout=subprocess.PIPE, text=True
                )
                try:
                    assert echo.stdout is not None and echo.stdout.readline().strip() == "ready"
                    out[label] = round_trips(session, n, idle)
                finally:
                    echo.wait(timeout=20)
    finally:
        router.close()
    return out


def trajectories_per_s(robots: tuple[str, ...], window: float, warmup: float = 3.0) -> float:
    port = _free_port()
    curriculum = Path(os.environ.get("TMPDIR", "/tmp")) / f"sarl-bench-{os.getpid()}-{port}.json"
    curriculum.write_text(_user_curriculum(10**6).model_dump_json())
    sup = Supervisor(
        robots=robots,
        listen=(f"tcp/127.0.0.1:{port}",),
        out=io.StringIO(),
        extra_args={"agent": ["--curriculum", str(curriculum)], "learner": ["--algorithm", "reinforce"]},
    )
    try:
        sup.start()
        with open_session(SessionConfig(connect=(f"tcp/127.0.0.1:{port}",))) as session:

            def consumed() -> int:
                cmd = LearnerCommand(command="status")
                return query(session, keys.LEARNER_CONTROL, cmd, LearnerStatus).trajectories_consumed

            time.sleep(warmup)  # a benchmark's measurement window, not a synchronisation
            n0, t0 = consumed(), time.perf_counter()
            time.sleep(window)
            return rate(consumed() - n0, time.perf_counter() - t0)
    finally:
        sup.stop()
        curriculum.unlink(missing_ok=True)


def cold_starts(n: int) -> list[float]:
    out = []
    for _ in range(n):
        sup = Supervisor(
            listen=(f"tcp/127.0.0.1:{_free_port()}",),
            out=io.StringIO(),
            extra_args={"agent": ["--episodes", "1", "--wait"]},
        )
        try:
            out.append(sup.start())
        finally:
            sup.stop()
    return out


def run(steps: int = 2000, rounds: int = 3, window: float = 10.0) -> str:
    loops = loop_rates(steps, rounds)
    ratios = [z / i for z, i in zip(loops["zenoh"], loops["in_process"], strict=True)]
    pairs = interleaved(
        3,
        {
            "one": lambda: trajectories_per_s(("tb0",), window),
            "two": lambda: trajectories_per_s(("tb0", "tb1"), window),
        },
    )
    one, two = pairs["one"], pairs["two"]
    cold = cold_starts(3)
    echo = echo_round_trips()
    return "\n".join(
        [
            f"sarl bench transport ({steps} control steps x {rounds} interleaved rounds; medians)",
            f"  agent-environment loop in-process     {median(loops['in_process']):7.0f} control steps/s",
            f"  agent-environment loop over zenoh     {median(loops['zenoh']):7.0f} control steps/s"
            f"   ({median(ratios):.3f} of in-process; target >= 0.85)",
            f"  trajectories/s into one learner, 1 pair   {median(one):6.1f}",
            f"  trajectories/s into one learner, 2 pairs  {median(two):6.1f}   ({median(two) / median(one):.2f}x;"
            " target 1.6x on 2 cores; runs " + ", ".join(f"{t / o:.2f}" for o, t in zip(one, two, strict=True)) + ")",
            f"  supervisor cold start to all ready    {median(cold):7.2f} s   (runs: "
            + ", ".join(f"{c:.2f}" for c in cold)
            + "; target < 3 s)",
            f"  bare zenoh round trip via the router  {echo['back_to_back'] * 1e3:7.2f} ms back-to-back, "
            f"{echo['after_1ms_idle'] * 1e3:.2f} ms after 1 ms idle",
        ]
    )
