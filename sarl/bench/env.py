"""`sarl bench env`: control steps per second of the environment core, beside bare pybullet.

Measured side by side, interleaved round by round in one run:

- physics, bare and core, in alternating blocks of 20 control steps on one world (built by the core):
  the physics_hz/control_hz `stepSimulation` calls of a control step alone; those plus the
  `setJointMotorControlArray` before them; and `RescueEnvCore.step` (clipping, kinematics, motors,
  physics, pose, observation, reward, termination). The core's cost over its physics is the target
  (≤ 1.25x, issue 23), and the difference is "the rest";
- rebuild: one episode's `reset` (resetSimulation, loadURDF, target, patches, settling substeps);
- core + resets: the same with a fresh episode (`resetSimulation` + reload) every `episode_len` steps;
- two processes: two worker processes running the core loop at the same time (each its own DIRECT
  client), started together after both have built their world.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np
import pybullet as pb

from sarl.bench.options import EnvOptions
from sarl.bench.timing import interleaved, median, rate
from schemas.messages import TaskSpec, TerrainPatch
from services.environment.config import EnvConfig
from services.environment.core import RescueEnvCore
from services.environment.robot import wheel_speeds
from services.world_control.tasks import paper_task

#: A control step's cost over its bare physics (issue 23); `.ci/run` fails beyond this plus 20%.
PHYSICS_TARGET = 1.25
#: A gentle circle (radius 1.67 m) that keeps the robot inside the arena for any number of steps.
COMMAND = (0.5, 0.3)


def every_factor(task: TaskSpec) -> TaskSpec:
    """`task` with every factor on that costs a step anything: a worn wheel, a bearing offset, latency, a
    payload, noise on both readings, a visible range, dropouts, the arrival test and a sand band (a time limit only ends
    episodes sooner; it is left off so that one episode lasts the measurement)."""
    sand = TerrainPatch(kind="sand", x_min=-5.0, x_max=5.0, y_min=-0.5, y_max=0.5, mu1=0.3, mu2=0.25)
    return task.model_copy(update={"wheel_gain_left": 0.8, "bearing_offset": 0.3, "latency_steps": 2, "payload": 1.5,
                                   "noise_d": 0.05, "noise_omega": 0.05, "visible_range": 6.0, "dropout_rate": 0.05,
                                   "dropout_steps": 3, "arrival_turn_rate": 0.5, "patches": (sand,)})  # fmt: skip


def _core(task_index: int = 1, config: EnvConfig | None = None, factors: bool = False) -> RescueEnvCore:
    task = paper_task(task_index)
    core = RescueEnvCore(config or EnvConfig(), every_factor(task) if factors else task)
    core.reset(np.random.default_rng(0), start=(0.0, -1.6, 0.0), target=(0.0, 1.0), max_steps=10**5)
    return core


def _drive_seconds(core: RescueEnvCore, steps: int, motors_timed: bool) -> float:
    """Seconds spent driving the core's world directly for `steps` control steps: the 24 `stepSimulation`
    calls of each, with the motor command on the clock (`motors_timed`) or off it."""
    sim = core.sim
    cid, body, wheels = sim._client, sim._robot, sim._wheels
    left, right = wheel_speeds(*COMMAND)
    forces = (sim.motor_force, sim.motor_force)
    spent = 0.0
    for _ in range(steps):
        t0 = time.perf_counter()
        pb.setJointMotorControlArray(
            body, wheels, pb.VELOCITY_CONTROL, targetVelocities=(left, right), forces=forces, physicsClientId=cid
        )
        t1 = time.perf_counter()
        for _ in range(sim.substeps):
            pb.stepSimulation(physicsClientId=cid)
        spent += time.perf_counter() - (t0 if motors_timed else t1)
    return spent


def alternating_steps_per_s(core: RescueEnvCore, steps: int, block: int = 20) -> dict[str, float]:
    """Control steps per second of the physics alone (24 `stepSimulation`), bare pybullet (motors + physics)
    and the core's `step`, in alternating blocks of `block` steps on the same world: on a shared machine
    the noise then falls on all three alike, so their ratios hold."""
    spent, blocks = {"physics": 0.0, "bare": 0.0, "core": 0.0}, max(1, steps // block)
    for _ in range(blocks):
        spent["physics"] += _drive_seconds(core, block, motors_timed=False)
        spent["bare"] += _drive_seconds(core, block, motors_timed=True)
        t0 = time.perf_counter()
        for _ in range(block):
            core.step(*COMMAND)
        spent["core"] += time.perf_counter() - t0
    return {name: rate(blocks * block, seconds) for name, seconds in spent.items()}


def rebuild_ms(core: RescueEnvCore, episodes: int) -> float:
    """Median time (ms) of one episode's world rebuild: `reset` (resetSimulation, loadURDF, the target and
    patches, the settling substeps) at random draws."""
    rng, times = np.random.default_rng(2), []
    for _ in range(episodes):
        t0 = time.perf_counter()
        core.reset(rng, max_steps=10**5)
        times.append(time.perf_counter() - t0)
    core.reset(np.random.default_rng(0), start=(0.0, -1.6, 0.0), target=(0.0, 1.0), max_steps=10**5)
    return 1e3 * median(times)


def core_steps_per_s(core: RescueEnvCore, steps: int) -> float:
    t0 = time.perf_counter()
    for _ in range(steps):
        core.step(*COMMAND)
    return rate(steps, time.perf_counter() - t0)


def core_with_resets_steps_per_s(core: RescueEnvCore, steps: int, episode_len: int = 200) -> float:
    """Episodes from random draws; a new one every `episode_len` steps or when one ends."""
    rng = np.random.default_rng(1)
    t0 = time.perf_counter()
    o = core.reset(rng, max_steps=episode_len)
    for _ in range(steps):
        if o.terminated or o.truncated:
            o = core.reset(rng, max_steps=episode_len)
        o = core.step(*COMMAND)
    result = rate(steps, time.perf_counter() - t0)
    core.reset(np.random.default_rng(0), start=(0.0, -1.6, 0.0), target=(0.0, 1.0), max_steps=10**5)
    return result


def core_step_ms_after_idle(core: RescueEnvCore, steps: int, idle: float) -> float:
    """Median time of one core step (ms) when the process sleeps `idle` s before each one, as a lockstep
    service does while its request travels."""
    times = []
    for _ in range(steps):
        if idle:
            time.sleep(idle)  # the quiet being measured, not a synchronisation
        t0 = time.perf_counter()
        core.step(*COMMAND)
        times.append(time.perf_counter() - t0)
    return 1e3 * median(times)


def worker(steps: int) -> None:
    """Subprocess entry: build, say ready, wait for 'go', run the core loop, print JSON."""
    core = _core()
    print("ready", flush=True)
    sys.stdin.readline()
    print(json.dumps({"steps_per_s": core_steps_per_s(core, steps)}), flush=True)
    core.close()


def two_processes(steps: int) -> list[float]:
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "sarl.bench.env", "--worker", str(steps)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        for _ in range(2)
    ]
    try:
        for p in procs:
            assert p.stdout is not None
            while p.stdout.readline().strip() != "ready":
                pass
        for p in procs:
            assert p.stdin is not None
            p.stdin.write("go\n")
            p.stdin.flush()
        return [json.loads(p.stdout.readline())["steps_per_s"] for p in procs]  # type: ignore[union-attr]
    finally:
        for p in procs:
            p.wait(timeout=120)


def run(steps: int = EnvOptions.steps, rounds: int = EnvOptions.rounds) -> dict[str, float]:
    core, factored = _core(), _core(factors=True)
    results = interleaved(
        rounds,
        {
            "alternating": lambda: alternating_steps_per_s(core, steps),
            "core_resets": lambda: core_with_resets_steps_per_s(core, steps),
            "core_factors": lambda: core_steps_per_s(factored, steps),
        },
    )
    factored.close()
    for name in ("physics", "bare", "core"):
        results[name] = [r[name] for r in results["alternating"]]  # type: ignore[index]
    ratios = [b / c for b, c in zip(results["bare"], results["core"], strict=True)]
    over_physics = [p / c for p, c in zip(results["physics"], results["core"], strict=True)]
    rest = [1e3 / c - 1e3 / p for p, c in zip(results["physics"], results["core"], strict=True)]
    rebuild = rebuild_ms(core, max(5, steps // 100))
    factor_cost = [c / f for c, f in zip(results["core"], results["core_factors"], strict=True)]
    hot = core_step_ms_after_idle(core, steps // 4, 0.0)
    idle = core_step_ms_after_idle(core, steps // 4, 0.001)
    core.close()
    pair = [two_processes(steps) for _ in range(max(1, rounds // 2))]
    return {
        "steps": steps,
        "rounds": rounds,
        "physics_steps_per_s": median(results["physics"]),
        "bare_steps_per_s": median(results["bare"]),
        "core_steps_per_s": median(results["core"]),
        "core_with_resets_steps_per_s": median(results["core_resets"]),
        "core_every_factor_steps_per_s": median(results["core_factors"]),
        "every_factor_step_cost": median(factor_cost),
        "bare_over_core": median(ratios),
        "core_over_physics": median(over_physics),
        "physics_ms_per_step": 1e3 / median(results["physics"]),
        "rest_ms_per_step": median(rest),
        "rebuild_ms_per_episode": rebuild,
        "two_process_per_process_steps_per_s": median([min(p) for p in pair]),
        "two_process_total_steps_per_s": median([sum(p) for p in pair]),
        "step_ms_hot": hot,
        "step_ms_after_1ms_idle": idle,
    }


def report(figures: dict[str, float]) -> str:
    f = figures
    return "\n".join(
        [
            f"sarl bench env: {f['steps']} control steps x {f['rounds']} interleaved rounds, 10 Hz control / 240 Hz "
            "physics",
            f"  physics alone (24 stepSimulation)            {f['physics_steps_per_s']:8.0f} control steps/s"
            f"   ({f['physics_ms_per_step']:.3f} ms a step)",
            f"  bare pybullet (motors + 24 stepSimulation)   {f['bare_steps_per_s']:8.0f} control steps/s",
            f"  environment core, one process                {f['core_steps_per_s']:8.0f} control steps/s"
            f"   (core costs {f['bare_over_core']:.3f}x bare, {f['core_over_physics']:.3f}x its physics; target "
            f"<= {PHYSICS_TARGET}x: the rest, observation, reward, motors and Python, {f['rest_ms_per_step']:.3f} ms)",
            f"  world rebuild per episode (resetSimulation + loadURDF + settling) {f['rebuild_ms_per_episode']:.2f} ms",
            f"  environment core incl. a reset every 200     {f['core_with_resets_steps_per_s']:8.0f} control steps/s",
            f"  environment core, every task factor on       {f['core_every_factor_steps_per_s']:8.0f} control steps/s"
            f"   (a step costs {f['every_factor_step_cost']:.3f}x the plain core's; target <= 1.1x)",
            f"  two processes, slower of the two             "
            f"{f['two_process_per_process_steps_per_s']:8.0f} control steps/s"
            f"   (total {f['two_process_total_steps_per_s']:.0f}; target >= 450 per process)",
            f"  one core step back-to-back {f['step_ms_hot']:.3f} ms; "
            f"after 1 ms of idle {f['step_ms_after_1ms_idle']:.3f} ms",
        ]
    )


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--worker":
        worker(int(sys.argv[2]))
