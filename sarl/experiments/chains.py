"""Lifelong chains: one learner meets a sequence of tasks, the way an agent of the services would.

A chain is one (method, base learner, seed): the tasks in the seed's order, each trained for `budget`
trajectories through the agent's `rollout` and the learner's `consume` (the services' path), its
published policy evaluated deterministically every `eval_every` trajectories on held-out starts.
Methods differ only in where a new task starts (docs/experiments.md, "Lifelong"):

- ``scratch``: θ_u on every task (the paper's protocol);
- ``previous``: the previous task's final θ (naive transfer);
- ``mean``: the mean of the final θ of every task so far (naive transfer's stronger form);
- ``pg-ella``: PG-ELLA's warm start (the basis's mean policy runs the exploratory session, encoded
  against L); θ_u on the first task, where there is no basis yet.

Every method then takes the same base-learner steps (REINFORCE or eNAC) with the same settings; σ starts
afresh on every task, so only θ transfers. Chains are independent jobs of the lifelong experiment
(`lifelong.run_lifelong_chain`, which sends an `over_services` one through `over_services.py` instead).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from sarl.experiments.episode_log import EpisodeLog
from sarl.in_process import make_env
from schemas.messages import TaskSpec
from services.agent.evaluation import Evaluation, evaluate, evaluation_seeds
from services.agent.rollout import EpisodeTag, rollout
from services.environment.config import EnvConfig
from services.learner import algorithms
from services.learner.enac import ENAC
from services.learner.gaussian_pg import PGConfig
from services.learner.pg_ella import PGELLAConfig, PGELLALearner
from services.learner.pg_ella_basis import effective_rank
from services.policies import GaussianLinearPolicy, from_params

METHODS = ("scratch", "previous", "mean", "pg-ella")
BASES = ("reinforce", "enac")


def base_config(base: str, transfer: str = "none") -> PGConfig:
    """The base learner's default settings, starting a task without a transferred θ at θ_u, with the
    learner's own naive transfer (`PGConfig.transfer`: what `sarl learner --set reinforce.transfer=...`
    sets in the services)."""
    defaults = ENAC.default_config if base == "enac" else PGConfig()
    return PGConfig.from_dict({"initial": "user", "transfer": transfer}, defaults)


@dataclass(frozen=True)
class ChainJob:
    """One lifelong chain. pg_ella: PGELLAConfig fields beyond k/base (e.g. warm_start, normalize_hessian);
    log: a CSV path the chain appends one row per episode to (None: no log)."""

    method: str
    base: str
    seed: int
    tasks: tuple[TaskSpec, ...]
    budget: int = 20
    eval_every: int = 10
    n_eval: int = 10
    reward: str = "exit"
    k: int = 3
    observe_tasks: int | None = None
    pg_ella: dict = field(default_factory=dict)
    variant: str = ""
    over_services: bool = False
    log: str | None = None

    def __post_init__(self) -> None:
        if self.method not in METHODS or self.base not in BASES:
            raise ValueError(f"method must be one of {METHODS} and base one of {BASES}")
        if self.budget < self.eval_every or self.budget % self.eval_every:
            raise ValueError(f"budget ({self.budget}) must be a positive multiple of eval_every ({self.eval_every})")

    @property
    def name(self) -> str:
        return f"{self.method}/{self.base}{self.variant}/seed{self.seed}"


def make_chain_learner(job: ChainJob):
    if job.method == "pg-ella":
        config = PGELLAConfig(
            k=job.k, base=job.base, pg=base_config(job.base), observe_tasks=job.observe_tasks, **job.pg_ella
        )
        return PGELLALearner(config)
    transfer = job.method if job.method in ("previous", "mean") else "none"
    return algorithms.make(job.base, config=base_config(job.base, transfer))


def _published(learner, task: int):
    return from_params(learner.policy_params(task, 0))


def run_chain(job: ChainJob) -> dict:
    """Train the chain; returns {job, tasks: [per-task record], reverse: PG-ELLA's re-evaluation}.

    A task's record: position, task, name, curve (evaluations at `at`), theta (final published θ), and for
    PG-ELLA model (its Evaluation of θ = L s when the task ended) and model_theta.
    """
    learner = make_chain_learner(job)
    seeds = evaluation_seeds(job.n_eval)
    log = EpisodeLog(job.log) if job.log else None
    train_env = make_env(job.tasks[0], EnvConfig(reward=job.reward))  # type: ignore[arg-type]
    eval_env = make_env(job.tasks[0])  # evaluation is always under the paper's reward
    rng = np.random.default_rng(np.random.SeedSequence([job.seed, 77]))
    records, episode = [], 0
    try:
        for position, task in enumerate(job.tasks):
            train_env.set_task(task)
            eval_env.set_task(task)
            curve, at = [], []
            for n in range(job.budget + 1):
                if n % job.eval_every == 0:
                    e = evaluate(eval_env, _published(learner, task.index), task.index, seeds)
                    curve.append(e)
                    at.append(n)
                    if log:
                        log.evaluation(job.name, job.method, job.seed, task.index, n, e, position)
                if n == job.budget:
                    break
                tag = EpisodeTag(episode=episode, seq=episode, task=task.index, source="learned", version=episode)
                trajectory = rollout(train_env, _published(learner, task.index), rng, tag, int(rng.integers(2**62)))
                learner.consume(trajectory)
                if log:
                    log.training(job.name, job.method, job.seed, task.index, n, trajectory, position)
                episode += 1
            theta = np.array(_published(learner, task.index).theta)
            record = {
                "position": position,
                "task": task.index,
                "name": task.name,
                "at": at,
                "curve": [asdict(e) for e in curve],
                "theta": theta.tolist(),
            }
            if job.method == "pg-ella" and task.index in learner.modelled_tasks():
                model_theta = learner.theta(task.index)
                record["model_theta"] = model_theta.tolist()
                record["model"] = asdict(evaluate(eval_env, GaussianLinearPolicy(model_theta), task.index, seeds))
            records.append(record)
        out = {"job": job_dict(job), "tasks": records, "reverse": []}
        if job.method == "pg-ella":
            out["reverse"] = _reevaluate(learner, job, eval_env, seeds)
            L = learner.model.L
            out["basis"] = {
                "L": L.tolist(),
                "singular_values": np.linalg.svd(L, compute_uv=False).tolist(),
                "effective_rank": effective_rank(L),
            }
        return out
    finally:
        train_env.core.close()
        eval_env.core.close()
        if log:
            log.close()


def _reevaluate(learner: PGELLALearner, job: ChainJob, env, seeds: list[int]) -> list[dict]:
    """Every observed task's θ = L s under the final L (reverse transfer), in chain order."""
    out = []
    for position, task in enumerate(job.tasks):
        if task.index not in learner.modelled_tasks():
            continue
        env.set_task(task)
        theta = learner.theta(task.index)
        e: Evaluation = evaluate(env, GaussianLinearPolicy(theta), task.index, seeds)
        out.append({"position": position, "task": task.index, "theta": theta.tolist(), **asdict(e)})
    return out


def job_dict(job: ChainJob) -> dict:
    """The job as JSON (its tasks by index), with its name."""
    d = asdict(job)
    d["tasks"] = [t.index for t in job.tasks]
    d["name"] = job.name
    return d
