"""Learning runs in process, the way the services run them: every training episode is the agent's
`rollout` of the policy the learner publishes (`policy_params` -> `from_params`), and every trajectory
reaches the learner through the `consume` the learner service calls. Evaluation is the deterministic
policy on the fixed evaluation starts (`services.agent.evaluation`), always under the paper's reward.

Runs are independent jobs (`LearnJob`), so `sarl.workers.run_jobs` spreads them over worker processes.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from schemas.messages import TaskSpec
from services.agent.curriculum import Curriculum, Stage, UserPolicies
from services.agent.evaluation import (
    EVALUATION_STARTS,
    Evaluation,
    evaluate,
    evaluation_seeds,
    tuned_controller,
)
from services.agent.rollout import EpisodeTag, rollout
from services.agent.runner import AgentRunner, InProcessLearner
from services.environment.config import EnvConfig
from services.environment.core import RescueEnvCore
from services.environment.lockstep import LockstepEnv
from services.learner import algorithms
from services.learner.gaussian_pg import PGConfig
from services.learner.lpg_ftw_basis import LPGFTWConfig
from services.learner.pg_ella import PGELLAConfig
from services.learner.q_learning import QConfig, QLearning
from services.policies import THETA_USER, Command, DemonstrationPolicy, GaussianLinearPolicy, from_params
from services.world_control.tasks import paper_task


class ScriptedUser:
    """A user at the keyboard (discrete): Forward when roughly facing the target, else turn toward it."""

    mode = "discrete"

    def act(self, observation, rng):
        b = observation.omega_bin
        return Command(discrete=0 if b in (0, 1, 29) else (1 if b < 15 else 2))

    def deterministic(self):
        return self


def q_training(env: LockstepEnv, task: int, kind: str, q_user: float, seed: int, episodes: int):
    """Q-learning as the agent runs it: the p/q exploration (p = 0.2, q = `q_user`) of a curriculum stage of
    `episodes` on `task`, π_u learned from 10 demonstrations of `ScriptedUser`. Returns (learner, the
    AgentRunner, the stage, the demonstration policy); `runner.run_episode(task, stage, k)` runs episode k."""
    demo, demo_rng = DemonstrationPolicy(kind), np.random.default_rng(1000 + seed)
    for i in range(10):
        t = rollout(env, ScriptedUser(), demo_rng, EpisodeTag(episode=i, task=task), int(demo_rng.integers(2**62)))
        demo.add(t.discrete_states[:-1], t.action_indices)
    learner = QLearning(QConfig(kind=kind, p_random=0.2, q_user=q_user))
    stage = Stage(tasks=(task,), episodes_per_task=episodes, policy="mix")
    curriculum = Curriculum(stages=(stage,), default_algorithm="q-learning", seed=seed)
    select = lambda i: env.set_task(paper_task(i))  # noqa: E731
    runner = AgentRunner(env, curriculum, InProcessLearner(learner), select, user=UserPolicies(demonstrations=demo))
    return learner, runner, stage, demo


def make_env(task: TaskSpec, config: EnvConfig | None = None) -> LockstepEnv:
    env = LockstepEnv(RescueEnvCore(config or EnvConfig()), "tb0")
    env.set_task(task)
    return env


@dataclass(frozen=True)
class LearnJob:
    """One learner on one task from one seed: `budget` training trajectories, evaluated every `eval_every`.

    algorithm: "reinforce", "enac" or "pg-ella"; pg: the base learner's settings (dict of PGConfig
    fields); reward: the training reward option (evaluation always uses the paper's).
    """

    algorithm: str
    task: TaskSpec
    seed: int
    budget: int = 300
    eval_every: int = 100
    n_eval: int = EVALUATION_STARTS
    pg: dict = field(default_factory=dict)
    reward: str = "paper"
    label: str = ""


@dataclass
class LearnResult:
    job: LearnJob
    trajectories: list[int]
    evaluations: list[Evaluation]
    theta_at_evaluations: list[list[list[float]]]
    sigma: list[float]

    @property
    def theta(self) -> list[list[float]]:
        """The final θ (the one the last evaluation ran)."""
        return self.theta_at_evaluations[-1]

    @property
    def final(self) -> Evaluation:
        return self.evaluations[-1]

    def as_dict(self) -> dict[str, Any]:
        return {
            "algorithm": self.job.algorithm,
            "label": self.job.label,
            "task": self.job.task.index,
            "seed": self.job.seed,
            "trajectories": self.trajectories,
            "evaluations": [asdict(e) for e in self.evaluations],
            "theta": self.theta,
            "sigma": self.sigma,
            "theta_at_evaluations": self.theta_at_evaluations,
        }


def make_learner(algorithm: str, pg: dict):
    """A PG learner (REINFORCE, eNAC, PGPE, CMA-ES, PG-ELLA or LPG-FTW) with the base-learner settings `pg` (PGConfig
    fields)."""
    if algorithm not in ("reinforce", "enac", "pgpe", "cma-es", "pg-ella", "lpg-ftw"):
        raise ValueError(f"a learning job runs a PG learner (reinforce, enac, pgpe, cma-es, pg-ella, lpg-ftw), "
                         f"got {algorithm!r}")  # fmt: skip
    if algorithm in ("pg-ella", "lpg-ftw"):
        lifelong = PGELLAConfig if algorithm == "pg-ella" else LPGFTWConfig
        return algorithms.make(algorithm, config=lifelong(pg=PGConfig.from_dict(pg)))
    defaults = algorithms.REGISTRY[algorithm].default_config
    return algorithms.make(algorithm, config=PGConfig.from_dict(pg, defaults))


def learn(job: LearnJob) -> LearnResult:
    """Train and evaluate one job (see LearnJob)."""
    learner = make_learner(job.algorithm, job.pg)
    task = job.task.index
    train_env = make_env(job.task, EnvConfig(reward=job.reward))  # type: ignore[arg-type]
    eval_env = train_env if job.reward == "paper" else make_env(job.task)
    seeds = evaluation_seeds(job.n_eval)
    rng = np.random.default_rng(np.random.SeedSequence([job.seed, task]))
    counts, evals, thetas = [], [], []
    try:
        for i in range(job.budget + 1):
            if i % job.eval_every == 0 or i == job.budget:
                policy = from_params(learner.policy_params(task, i))
                thetas.append(np.asarray(policy.theta).tolist())
                counts.append(i)
                evals.append(evaluate(eval_env, policy, task, seeds))
            if i == job.budget:
                break
            params = learner.policy_params(task, i)
            tag = EpisodeTag(episode=i, seq=i, task=task, source="learned", algorithm=job.algorithm, version=i)
            trajectory = rollout(train_env, from_params(params), rng, tag, int(rng.integers(2**62)))
            learner.consume(trajectory)
        return LearnResult(job, counts, evals, thetas, np.asarray(learner.policy_params(task, 0).sigma).tolist())
    finally:
        train_env.core.close()
        if eval_env is not train_env:
            eval_env.core.close()


@dataclass(frozen=True)
class HeadroomJob:
    """θ_u against the per-task tuned controller on one task (`services.agent.evaluation`)."""

    task: TaskSpec
    n_eval: int = EVALUATION_STARTS
    tuning_starts: int = 10


def headroom(job: HeadroomJob) -> dict[str, Any]:
    """{task, name, pi_u, tuned, tuned_theta}: evaluation figures on the task's starts. (The random
    policy, which never succeeds and runs every episode to its limit, is left to the learning figures.)"""
    env = make_env(job.task)
    try:
        seeds = evaluation_seeds(job.n_eval)
        pi_u = evaluate(env, GaussianLinearPolicy(THETA_USER), job.task.index, seeds)
        theta, _ = tuned_controller(env, job.task.index, job.tuning_starts)
        tuned = evaluate(env, GaussianLinearPolicy(theta), job.task.index, seeds)
        return {
            "task": job.task.index,
            "name": job.task.name,
            "pi_u": asdict(pi_u),
            "tuned": asdict(tuned),
            "tuned_theta": theta.tolist(),
        }
    finally:
        env.core.close()
