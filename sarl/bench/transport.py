"""`sarl bench transport`: what the distributed shape costs, measured side by side in one run.

1. The lockstep loop: the agent's own `rollout` (π_u with noise, full episodes with their resets) over
   zenoh to the environment service in another process, against the same rollout on the in-process
   `LockstepEnv`. Short blocks of each alternate, both sides run the very same episodes (same seeds, a
   deterministic environment), and a variant's ratio is the median over block pairs of
   (over-zenoh steps/s) / (in-process steps/s), so machine noise hits both sides of a ratio alike.
   One environment process per variant (docs/transport.md explains each):

   | variant          | receive  | environment spins | agent waits                            | link        |
   |------------------|----------|-------------------|----------------------------------------|-------------|
   | callback         | callback | -                 | blocks on a queue                      | router      |
   | channel          | channel  | no                | polls every 0.1 ms                     | router      |
   | channel+spin     | channel  | 2 ms              | polls, spins from 70% of a usual wait  | router      |
   | direct+spin      | direct   | 2 ms              | blocks on a queue                      | router      |
   | peer (default)   | channel  | 2 ms              | polls, spins from 70% of a usual wait  | peer link   |
   | peer+shm         | channel  | 2 ms              | polls, spins from 70% of a usual wait  | peer, SHM   |
   | peer economical  | channel  | 0.5 ms            | naps through 60% of a usual wait       | peer link   |
   | secure           | channel  | 2 ms              | polls, spins from 70% of a usual wait  | router, TLS |

   `secure` is `channel+spin` under the secure profile (`sarl up --secure`: TLS, credentials, the access
   control; its links always go through the router), so the two side by side give what security costs.

   `peer` is the `hot` pace and `peer economical` the `economical` one (services/inbox.py `PACES`).

2. Trajectories/s into one learner from 1 and from 2 agent+environment pairs under the supervisor, counted
   by the learner over a fixed window after warm-up, in alternating rounds: one pair at the supervisor's
   pace for it (`hot`), one pair at `economical`, two pairs at the supervisor's pace for them
   (`economical`). The scaling is the median over rounds of the two pairs against the one pair at the same
   pace; the hot single pair shows what using the spare core buys.
3. Supervisor cold start: router up to every service's liveliness token seen.
4. A bare zenoh echo through the router, back-to-back and after 1 ms of quiet: the floor under (1).
"""

from __future__ import annotations

import io
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from deploy.supervisor import Supervisor
from sarl.bench.lockstep import DEFAULT_VARIANT, ROBOT, VARIANTS, Variant, remote_env, steps_of
from sarl.bench.options import TransportOptions
from sarl.bench.timing import interleaved, median, rate
from schemas import keys
from schemas.messages import LearnerCommand, LearnerStatus
from services.agent.curriculum import Curriculum, Stage
from services.agent.rollout import Env
from services.environment.core import RescueEnvCore
from services.environment.lockstep import LockstepEnv
from services.runtime import ServiceRuntime
from services.session import SessionConfig, free_port, open_session
from services.world_control.tasks import paper_task


class _Timed:
    """An Env that records how long each step took (s) and how long the agent took between a step's
    result and its next action (its turnaround, s)."""

    def __init__(self, env: Env):
        self.env, self.steps, self.turnarounds = env, [], []
        self._returned: float | None = None

    def reset(self, request):
        self._returned = None
        return self.env.reset(request)

    def step(self, action):
        t0 = time.perf_counter()
        if self._returned is not None:
            self.turnarounds.append(t0 - self._returned)
        result = self.env.step(action)
        self._returned = time.perf_counter()
        self.steps.append(self._returned - t0)
        return result


def _variant_ratios(local_env: LockstepEnv, variant: Variant, steps: int, rounds: int) -> dict[str, float]:
    with remote_env(variant) as over_zenoh:
        count = [0]
        steps_of(over_zenoh, 100, np.random.default_rng(99), count)  # warm-up: imports, first queries, peer link
        local, remote = _Timed(local_env), _Timed(over_zenoh)
        rng_z, rng_l = np.random.default_rng(0), np.random.default_rng(0)  # the same episodes on both sides
        runs = interleaved(
            rounds,
            {
                "in_process": lambda: steps_of(local, steps, rng_l, count),
                "zenoh": lambda: steps_of(remote, steps, rng_z, count),
            },
        )
    ratios = [z / i for z, i in zip(runs["zenoh"], runs["in_process"], strict=True)]
    return {
        "ratio": median(ratios),
        "ratio_min": min(ratios),
        "ratio_max": max(ratios),
        "zenoh_steps_per_s": median(runs["zenoh"]),
        "in_process_steps_per_s": median(runs["in_process"]),
        "same_steps_both_sides": len(remote.steps) == len(local.steps),
        "zenoh_step_ms": 1e3 * median(remote.steps),
        "in_process_step_ms": 1e3 * median(local.steps),
        "agent_turnaround_zenoh_us": 1e6 * median(remote.turnarounds),
        "agent_turnaround_in_process_us": 1e6 * median(local.turnarounds),
    }


def lockstep_ratios(steps: int, rounds: int, variants=VARIANTS) -> dict[str, dict[str, float]]:
    """Per variant: median over rounds of the zenoh/in-process ratio, and both medians in steps/s."""
    local = LockstepEnv(RescueEnvCore(task=paper_task(1)), ROBOT)
    try:
        return {v.name: _variant_ratios(local, v, steps, rounds) for v in variants}
    finally:
        local.core.close()


def echo_round_trips(n: int = 300) -> dict[str, float]:
    """Bare zenoh round trips through a router to another process: back-to-back and after 1 ms of idle."""
    from sarl.bench.echo import round_trips

    ep = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(SessionConfig(mode="router", connect=(), listen=(ep,)))
    out = {}
    try:
        with open_session(SessionConfig(connect=(ep,))) as session:
            for label, idle in (("back_to_back_s", 0.0), ("after_1ms_idle_s", 0.001)):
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


def _user_curriculum(episodes: int) -> Curriculum:
    return Curriculum(
        stages=(Stage(tasks=(1,), episodes_per_task=episodes, policy="user"),), seed=3, default_algorithm="reinforce"
    )


def trajectories_per_s(robots: tuple[str, ...], window: float, pace: str | None = None, warmup: float = 3.0) -> float:
    """Trajectories/s the learner counts from `robots` pairs under the supervisor (its default pace
    unless `pace` is given)."""
    port = free_port()
    curriculum = Path(os.environ.get("TMPDIR", "/tmp")) / f"sarl-bench-{os.getpid()}-{port}.json"
    curriculum.write_text(_user_curriculum(10**6).model_dump_json())
    sup = Supervisor(
        robots=robots,
        listen=(f"tcp/127.0.0.1:{port}",),
        out=io.StringIO(),
        extra_args={"agent": ["--curriculum", str(curriculum)], "learner": ["--algorithm", "reinforce"]},
        pace=pace,
    )
    try:
        sup.start()
        with ServiceRuntime("operator", "0", SessionConfig(connect=(f"tcp/127.0.0.1:{port}",)), False) as rt:

            def consumed() -> int:
                return rt.query(
                    keys.LEARNER_CONTROL, LearnerCommand(command="status"), LearnerStatus
                ).trajectories_consumed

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
            listen=(f"tcp/127.0.0.1:{free_port()}",),
            out=io.StringIO(),
            extra_args={"agent": ["--episodes", "1", "--wait"]},
        )
        try:
            out.append(sup.start())
        finally:
            sup.stop()
    return out


def run(
    steps: int = TransportOptions.steps,
    rounds: int = TransportOptions.rounds,
    window: float = 8.0,
    pair_rounds: int = 5,
    view_only: bool = False,
    view_rounds: int = 8,
    view_nice: int = TransportOptions.view_nice,
) -> dict:
    """Every figure of the benchmark, as a JSON-ready dict (`view_only`: the live view's section alone)."""
    from sarl.bench.view_cost import view_cost

    if view_only:
        return {"view": view_cost(rounds=view_rounds, nice=view_nice)}
    loops = lockstep_ratios(steps, rounds)
    pairs = interleaved(
        pair_rounds,
        {
            "one": lambda: trajectories_per_s(("tb0",), window),  # the supervisor's pace: hot
            "one_economical": lambda: trajectories_per_s(("tb0",), window, pace="economical"),
            "two": lambda: trajectories_per_s(("tb0", "tb1"), window),  # the supervisor's pace: economical
        },
    )
    per_round = [t / o for o, t in zip(pairs["one_economical"], pairs["two"], strict=True)]
    cold = cold_starts(3)
    return {
        "steps_per_block": steps,
        "rounds": rounds,
        "lockstep": loops,
        "lockstep_ratio": loops[DEFAULT_VARIANT]["ratio"],
        "default_variant": DEFAULT_VARIANT,
        "trajectories_per_s_one_pair": median(pairs["one"]),
        "trajectories_per_s_one_pair_economical": median(pairs["one_economical"]),
        "trajectories_per_s_two_pairs": median(pairs["two"]),
        # scaling at one pace: each round's 2-pair run against that round's 1-pair run, so host drift cancels
        "two_pair_scaling": median(per_round),
        "two_pair_scaling_runs": per_round,
        "two_pairs_over_one_hot_pair": median([t / o for o, t in zip(pairs["one"], pairs["two"], strict=True)]),
        "cold_start_s": median(cold),
        "cold_start_runs_s": cold,
        "echo": echo_round_trips(),
        "view": view_cost(rounds=view_rounds, nice=view_nice),
    }


def report(f: dict) -> str:
    from sarl.bench import view_cost

    if "lockstep" not in f:
        return "sarl bench transport, the view section\n" + view_cost.report(f["view"])
    lines = [
        f"sarl bench transport (lockstep: {f['rounds']} interleaved rounds of {f['steps_per_block']} control steps "
        "each side; medians)",
        "  lockstep loop over zenoh / in-process, per variant (min-max over rounds); steps/s zenoh | in-process",
    ]
    for name, v in f["lockstep"].items():
        mark = "  <- default" if name == f["default_variant"] else ""
        lines.append(
            f"    {name:<16} {v['ratio']:.3f} ({v['ratio_min']:.2f}-{v['ratio_max']:.2f})   "
            f"{v['zenoh_steps_per_s']:6.0f} | {v['in_process_steps_per_s']:6.0f}   "
            f"{v['zenoh_step_ms']:.2f} | {v['in_process_step_ms']:.2f}   "
            f"{v['agent_turnaround_zenoh_us']:4.0f} | {v['agent_turnaround_in_process_us']:4.0f}{mark}"
        )
    lines += [
        f"  lockstep ratio (default): {f['lockstep_ratio']:.3f}   (target >= 0.85, moonshot 0.95)",
        f"  trajectories/s into one learner, 1 pair (hot | economical)  {f['trajectories_per_s_one_pair']:6.1f} | "
        f"{f['trajectories_per_s_one_pair_economical']:.1f}",
        f"  trajectories/s into one learner, 2 pairs (economical)       {f['trajectories_per_s_two_pairs']:6.1f}   "
        f"({f['two_pair_scaling']:.2f}x one economical pair; target 1.6x on 2 cores; runs "
        + ", ".join(f"{r:.2f}" for r in f["two_pair_scaling_runs"])
        + f"; {f['two_pairs_over_one_hot_pair']:.2f}x one hot pair)",
        f"  supervisor cold start to all ready    {f['cold_start_s']:7.2f} s   (runs: "
        + ", ".join(f"{c:.2f}" for c in f["cold_start_runs_s"])
        + "; target < 3 s)",
        f"  bare zenoh round trip via the router  {f['echo']['back_to_back_s'] * 1e3:7.2f} ms back-to-back, "
        f"{f['echo']['after_1ms_idle_s'] * 1e3:.2f} ms after 1 ms idle",
        view_cost.report(f["view"]),
    ]
    return "\n".join(lines)
