"""`make demo`'s second part: a task the robot has never seen, started from a basis and its descriptor.

After the paper part, a second system (router, the services, one robot, tb2) runs the rescue family
(`world_control --family rescue`). Its learner is PG-ELLA restored from the expert basis
(`results/family-basis`, `sarl/expert_basis.py`: fit to the 40 tasks the family report tuned), and tb2's
curriculum is one family task that is not among them: rescue-47 (index 47 of the catalog with seed 0: the
left wheel at 48% of its speed, the bearing reading 0.59 rad off, a step of latency, a 1.6 kg payload,
noisy readings that drop out, 186 steps to arrive). The agent asks for the task's policy with its
descriptor, so the first evaluation runs the zero-shot θ̃ = L s̃(m), before any trajectory of the task;
then `unseen_episodes` trajectories train it (PGPE) and the end evaluation follows. The agent runs in
lockstep with the learner (`--sync`): PGPE's twin episodes must run the policies it asked for, in turn,
so this part depends on its seed alone.

Beside the start, on the same evaluation starts: θ_u (the agent's own evaluation of π_u) and the mean θ of
the basis's tasks (naive transfer's start), which this process evaluates while the system runs, on the
seeds the agent's evaluation draws (`evaluation_seeds`) and the task world_control sends.
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

from sarl.experiments.chains import family_task
from sarl.expert_basis import EXPERT_BASIS, mean_theta
from sarl.in_process import make_env
from sarl.supervised_run import SystemRun, run_system
from services.agent.curriculum import Curriculum, Stage
from services.agent.evaluation import evaluate, evaluation_seeds
from services.environment.config import EnvConfig
from services.learner.core import LearnerCore
from services.policies import GaussianLinearPolicy

#: The unseen task (module docstring) and its robot.
UNSEEN_TASK, ROBOT = 47, "tb2"
#: What the start must beat θ_u and the mean θ by, and where the task must end (docs/lifelong.md).
START_GAIN, END_SUCCESS = 0.30, 0.90


@dataclass
class UnseenRun:
    run: SystemRun
    task: int
    mean_theta: dict | None  # Evaluation of the basis's mean θ on the task's starts (None: interrupted)


def curriculum(plan) -> Curriculum:
    stage = Stage(tasks=(UNSEEN_TASK,), episodes_per_task=plan.unseen_episodes, policy="learned",
                  evaluate=plan.evaluate)  # fmt: skip
    return Curriculum(seed=plan.seed + 2, default_algorithm="pg-ella", stages=(stage,))


def evaluate_mean_theta(basis: str, task: int, n: int, reward: str) -> dict:
    """The mean θ of the basis's tasks on `task`'s `n` evaluation starts (in a worker process)."""
    learner = LearnerCore.restore(basis).instances["pg-ella"]
    env = make_env(family_task(task), EnvConfig(reward=reward))
    try:
        policy = GaussianLinearPolicy(mean_theta(learner), features=learner.config.pg.features)
        return asdict(evaluate(env, policy, task, evaluation_seeds(n)))
    finally:
        env.core.close()


def run(out: Path, plan, listen: tuple[str, ...] | None, console, basis: Path = EXPERT_BASIS,
        view: bool = False) -> UnseenRun:  # fmt: skip
    if not (basis / "hub.json").exists():
        raise FileNotFoundError(f"the expert basis {basis} is missing: make it with `sarl basis --out {basis}`")
    learner = ["--algorithm", "pg-ella", "--restore", str(basis), "--checkpoint-dir", str(out / "unseen-checkpoint")]
    extra = {
        "learner": learner,
        "world_control": ["--family", "rescue", "--seed", "0"],
        "environment": ["--reward", plan.reward],
    }  # fmt: skip
    with ProcessPoolExecutor(1) as pool:  # the baseline beside the system, on the other core
        mean = pool.submit(evaluate_mean_theta, str(basis), UNSEEN_TASK, plan.evaluate, plan.reward)
        system = run_system(out, "an unseen family task", {ROBOT: curriculum(plan)}, extra, listen, console,
                            "supervisor-unseen.log", ("--sync",), "run-unseen.mcap", view)  # fmt: skip
        if system.interrupted:  # (Ctrl-C reached the worker too: its figure is lost, the run's episodes are not)
            mean.cancel()
            return UnseenRun(system, UNSEEN_TASK, None)
        return UnseenRun(system, UNSEEN_TASK, mean.result())


def targets(task: dict) -> dict:
    """The unseen task's verdicts from its summary figures (start, pi_u, mean_theta, end)."""
    start = task["start"]["success"]
    out = {
        "start_minus_pi_u": start - task["pi_u"]["success"],
        "start_minus_mean_theta": start - task["mean_theta"]["success"],
        "end": task["end"]["success"],
    }
    out["holds"] = bool(min(out["start_minus_pi_u"], out["start_minus_mean_theta"]) >= START_GAIN
                        and out["end"] >= END_SUCCESS)  # fmt: skip
    return out
