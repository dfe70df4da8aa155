"""Lifelong chains on the rescue family: one learner meets a sequence of family tasks through the services'
path (the agent's `rollout`, trajectories carrying the task's descriptor, the learner's `consume`, the
policy a query with the descriptor would get), each task for `budget` trajectories.

Methods differ only in where a task starts (docs/lifelong.md, "The study on the family"):

- ``scratch``: θ_u; ``zero``: θ = 0;
- ``previous``, ``mean``: the previous task's final θ, the mean of the final θ so far (naive transfer);
- ``single-best``: the family report's single best θ (one compromise policy for every task);
- ``regression``: a ridge regression from the descriptor to the final θ of the tasks met so far (the
  fair competitor of a zero-shot start: the same data, no basis);
- ``pg-ella``, ``lpg-ftw``: the lifelong learners, zero-shot from the descriptor by default;
- ``oracle``: the family report's θ*_t of each task, evaluated and not trained (the reference of Start).

Per task the record holds the evaluation curve (Start at 0 trajectories, then every `eval_every`; Tune is
its last point), Update (after the basis update: LPG-FTW's fold, PG-ELLA's θ = L s), and after the last
task Final (every task's policy as it then stands: L s_t under the final L for the lifelong learners; a
single-task learner keeps each task's θ, so its Final is its Tune).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from sarl.experiments.episode_log import EpisodeLog
from sarl.experiments.family_headroom import descriptor_regression
from sarl.in_process import make_env
from services.agent.evaluation import Evaluation, evaluate, evaluation_seeds
from services.agent.rollout import EpisodeTag, rollout
from services.environment.config import EnvConfig
from services.features import RICH
from services.learner import algorithms
from services.learner.enac import ENAC
from services.learner.gaussian_pg import PGConfig
from services.learner.lpg_ftw import LPGFTWLearner
from services.learner.lpg_ftw_basis import LPGFTWConfig
from services.learner.pg_ella import PGELLAConfig, PGELLALearner
from services.learner.pgpe import PGPE
from services.policies import GaussianLinearPolicy, ParameterExploringPolicy, from_params, gaussian_params
from services.world_control.tasks import TaskCatalog

METHODS = ("scratch", "zero", "previous", "mean", "single-best", "regression", "pg-ella", "lpg-ftw", "oracle")
LIFELONG = ("pg-ella", "lpg-ftw")
BASES = ("reinforce", "enac", "pgpe")
FAMILY, CATALOG_SEED = "rescue", 0


def family_task(index: int):
    """Task `index` of the rescue catalog the family report tuned (with its descriptor)."""
    return TaskCatalog(seed=CATALOG_SEED, family=FAMILY).get(index)


@dataclass(frozen=True)
class FamilyChainJob:
    """One chain. learner: LPGFTWConfig / PGELLAConfig fields beyond k and base (e.g. zero_shot,
    update_tasks); pg: PGConfig fields over the base learner's defaults; single_best: the family's single
    best θ (2, n) (``single-best``); oracle: θ*_t per task of `tasks`, in order (``oracle``)."""

    method: str
    base: str
    seed: int
    tasks: tuple[int, ...]
    budget: int = 30
    eval_every: int = 10
    n_eval: int = 20
    reward: str = "exit"
    k: int = 3
    learner: dict = field(default_factory=dict)
    pg: dict = field(default_factory=dict)
    single_best: tuple | None = None
    oracle: tuple | None = None
    variant: str = ""
    over_services: bool = False
    log: str | None = None

    def __post_init__(self) -> None:
        if self.method not in METHODS or self.base not in BASES:
            raise ValueError(f"method must be one of {METHODS} and base one of {BASES}")
        if self.budget < self.eval_every or self.budget % self.eval_every:
            raise ValueError(f"budget ({self.budget}) must be a positive multiple of eval_every ({self.eval_every})")
        if (self.method == "single-best") != (self.single_best is not None):
            raise ValueError("single_best is the single-best method's θ, and only its")
        if self.method == "oracle" and (self.oracle is None or len(self.oracle) != len(self.tasks)):
            raise ValueError("the oracle needs θ*_t for each of its tasks")

    @property
    def name(self) -> str:
        return f"{self.method}/{self.base}{self.variant}/seed{self.seed}"


def pg_config(job: FamilyChainJob) -> PGConfig:
    """The base learner's settings on the family: the rich features (no mirror), θ_u for a new task (θ = 0
    for ``zero``), naive transfer for ``previous`` and ``mean``, then the job's own."""
    defaults = {"enac": ENAC.default_config, "pgpe": PGPE.default_config}.get(job.base, PGConfig())
    own = {"features": RICH.name, "mirror": False, "initial": "zero" if job.method == "zero" else "user",
           "transfer": job.method if job.method in ("previous", "mean") else "none"}  # fmt: skip
    return PGConfig.from_dict({**own, **job.pg}, defaults)


def make_chain_learner(job: FamilyChainJob):
    pg = pg_config(job)
    if job.method == "pg-ella":
        return PGELLALearner(PGELLAConfig(k=job.k, base=job.base, pg=pg, **job.learner))
    if job.method == "lpg-ftw":
        return LPGFTWLearner(LPGFTWConfig(k=job.k, base=job.base, pg=pg, **job.learner))
    return algorithms.make(job.base, config=pg)


def published(learner, task: int, descriptor: tuple[float, ...]) -> GaussianLinearPolicy | ParameterExploringPolicy:
    """The policy an agent's query for `task`, carrying its descriptor, is answered with (LearnerCore.policy)."""
    ask = getattr(learner, "zero_shot_params", None)
    params = ask(task, 0, descriptor) if ask and descriptor else learner.policy_params(task, 0)
    return from_params(params)


def _modelled_theta(learner, task: int) -> np.ndarray | None:
    """A lifelong learner's θ of `task` as its basis has it (L s_t), None for the others or a task not coded."""
    if isinstance(learner, LPGFTWLearner):
        return learner.theta(task) if task in learner.codes else None
    if isinstance(learner, PGELLALearner):
        return learner.theta(task) if task in learner.modelled_tasks() else None
    return None


class _Chain:
    """One chain's environments, evaluation starts, generator and log."""

    def __init__(self, job: FamilyChainJob):
        first = family_task(job.tasks[0])
        self.job, self.seeds = job, evaluation_seeds(job.n_eval)
        self.train_env = make_env(first, EnvConfig(reward=job.reward))  # type: ignore[arg-type]
        self.eval_env = make_env(first)  # evaluation: the paper's reward, success within the time limit
        self.rng = np.random.default_rng(np.random.SeedSequence([job.seed, 78]))
        self.log = EpisodeLog(job.log) if job.log else None
        self.episode = 0

    def evaluate(self, theta, task: int, n: int, position: int) -> Evaluation:
        if isinstance(theta, GaussianLinearPolicy | ParameterExploringPolicy):
            policy = theta.deterministic()  # (evaluate runs the mean either way)
        else:
            policy = GaussianLinearPolicy(theta, features=RICH.name)
        e = evaluate(self.eval_env, policy, task, self.seeds)
        if self.log:
            self.log.evaluation(self.job.name, self.job.method, self.job.seed, task, n, e, position)
        return e

    def train(self, learner, spec, n: int, position: int) -> None:
        """One learned trajectory of the task's published policy, carrying its descriptor, into `consume`."""
        tag = EpisodeTag(episode=self.episode, seq=self.episode, task=spec.index, source="learned",
                         version=self.episode)  # fmt: skip
        policy = published(learner, spec.index, spec.descriptor)
        trajectory = rollout(self.train_env, policy, self.rng, tag, int(self.rng.integers(2**62)))
        learner.consume(trajectory.model_copy(update={"task_descriptor": spec.descriptor}))
        if self.log:
            self.log.training(self.job.name, self.job.method, self.job.seed, spec.index, n, trajectory, position)
        self.episode += 1

    def close(self) -> None:
        self.train_env.core.close()
        self.eval_env.core.close()
        if self.log:
            self.log.close()


def _start(learner, job: FamilyChainJob, spec, tuned: dict[int, tuple]) -> None:
    """Give the task the start of a method that sets it from outside the learner (through `adopt`)."""
    if job.method == "single-best":
        theta = np.array(job.single_best)
    elif job.method == "regression" and len(tuned) >= 2:
        known = list(tuned.values())
        predict = descriptor_regression(np.array([m for m, _ in known]), np.array([th for _, th in known]))
        theta = predict(np.array(spec.descriptor))
    else:
        return
    sigma = np.array(learner.config.sigma_init)
    learner.adopt(gaussian_params(learner.name, spec.index, 0, GaussianLinearPolicy(theta, sigma, features=RICH.name)))


def run_family_chain(job: FamilyChainJob) -> dict:
    """Train the chain; returns {job, tasks: [per-task record], final: [per-task Final, in chain order]}."""
    chain = _Chain(job)
    try:
        if job.method == "oracle":
            return _oracle(job, chain)
        learner, records, tuned = make_chain_learner(job), [], {}
        for position, index in enumerate(job.tasks):
            spec = family_task(index)
            chain.train_env.set_task(spec)
            chain.eval_env.set_task(spec)
            _start(learner, job, spec, tuned)
            curve, at, start = [], [], published(learner, index, spec.descriptor)
            for n in range(job.budget + 1):
                if n % job.eval_every == 0:
                    policy = start if n == 0 else published(learner, index, spec.descriptor)
                    curve.append(chain.evaluate(policy, index, n, position))
                    at.append(n)
                if n < job.budget:
                    chain.train(learner, spec, n, position)
            theta = np.array(published(learner, index, spec.descriptor).theta)
            tuned[index] = (spec.descriptor, theta)
            record = {"position": position, "task": index, "name": spec.name, "at": at,
                      "curve": [asdict(e) for e in curve], "start_theta": np.asarray(start.theta).tolist(),
                      "theta": theta.tolist()}  # fmt: skip
            if isinstance(learner, LPGFTWLearner):
                learner.end_task(index)
            model = _modelled_theta(learner, index)
            if model is not None:
                record["update"] = asdict(chain.evaluate(model, index, job.budget, position))
                record["update_theta"] = np.asarray(model).tolist()
            records.append(record)
        return {"job": job_dict(job), "tasks": records, "final": _final(learner, job, chain, records)}
    finally:
        chain.close()


def _final(learner, job: FamilyChainJob, chain: _Chain, records: list[dict]) -> list[dict]:
    """Every task's policy after the last task: the lifelong learners' L s_t re-evaluated, the others' Tune."""
    out = []
    for r in records:
        model = _modelled_theta(learner, r["task"])
        if job.method not in LIFELONG or model is None:
            out.append({"task": r["task"], **r["curve"][-1]})
            continue
        spec = family_task(r["task"])
        chain.eval_env.set_task(spec)
        e = chain.evaluate(model, r["task"], job.budget, r["position"])
        out.append({"task": r["task"], "theta": np.asarray(model).tolist(), **asdict(e)})
    return out


def _oracle(job: FamilyChainJob, chain: _Chain) -> dict:
    """θ*_t on each task's evaluation starts: every figure of the record is that one evaluation."""
    records = []
    for position, (index, theta) in enumerate(zip(job.tasks, job.oracle, strict=True)):
        chain.eval_env.set_task(family_task(index))
        e = asdict(chain.evaluate(np.array(theta), index, 0, position))
        records.append({"position": position, "task": index, "name": family_task(index).name, "at": [0, job.budget],
                        "curve": [e, e], "theta": theta, "update": e})  # fmt: skip
    return {"job": job_dict(job), "tasks": records, "final": [{"task": r["task"], **r["update"]} for r in records]}


def job_dict(job: FamilyChainJob) -> dict:
    d = asdict(job)
    d["name"] = job.name
    d.pop("single_best")
    d.pop("oracle")
    return d
