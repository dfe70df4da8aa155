"""Lifelong chains: one learner meets a sequence of tasks, the way an agent of the services would.

A chain is one (method, base learner, seed) of a study: the tasks in the seed's order, each trained for
`budget` trajectories through the agent's `rollout` and the learner's `consume` (the services' path), the
policy it publishes evaluated deterministically every `eval_every` trajectories on held-out starts. The two
studies (`STUDIES`) run the same loop on their own tasks:

- ``friction`` (`sarl experiment lifelong`): the paper's five tasks and sampled `skid` tasks, the paper's
  features; no task carries a descriptor;
- ``family`` (`sarl experiment lifelong-family`): tasks of the `rescue` family the family report tuned,
  the rich features; every trajectory and policy query carries the task's descriptor (the zero-shot start).

Methods differ only in where a new task starts (docs/experiments.md, "Lifelong"; docs/lifelong.md):

- ``scratch``: θ_u; ``zero``: θ = 0;
- ``previous``, ``mean``: the previous task's final θ, the mean of the final θ so far (naive transfer, the
  base learner's own `transfer` setting);
- ``single-best``: the family report's single best θ; ``regression``: a ridge regression from the
  descriptor to the final θ of the tasks met so far (both set from outside the learner, through `adopt`);
- ``pg-ella``, ``lpg-ftw``: the lifelong learners (zero-shot from the descriptor where there is one);
- ``oracle``: the family report's θ*_t of each task, evaluated and not trained (the reference of Start).

Every method then takes the same base-learner steps with the same settings (`settings`: one typed
`LearnerSettings`, made once). Per task the record holds the evaluation curve (Start at 0 trajectories,
Tune at the last), Update (after the basis update: LPG-FTW's fold, PG-ELLA's θ = L s) where the learner
has a model of the task, and after the last task Final (every task's policy as it then stands: L s_t under
the final L for the lifelong learners; a single-task learner keeps each task's θ, so its Final is its Tune).
A chain with `over_services` runs through `sarl up` instead (`over_services.run_lifelong_chain`, the same record).
"""

from __future__ import annotations

import functools
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from sarl.experiments.episode_log import EpisodeLog
from sarl.experiments.family_headroom import descriptor_regression
from sarl.in_process import make_env
from schemas.messages import TaskSpec
from services.agent.evaluation import Evaluation, check_seeds, evaluate, evaluation_seeds
from services.agent.rollout import EpisodeTag, rollout
from services.environment.config import EnvConfig
from services.features import DEFAULT_FEATURES, RICH
from services.learner import algorithms
from services.learner.cma_es import CMAES
from services.learner.enac import ENAC
from services.learner.gaussian_pg import LIFELONG_BASES, PGConfig
from services.learner.lpg_ftw import LPGFTWLearner
from services.learner.lpg_ftw_basis import LPGFTWConfig
from services.learner.pg_ella import PGELLAConfig, PGELLALearner
from services.learner.pg_ella_basis import effective_rank
from services.learner.pgpe import PGPE
from services.learner.settings import LearnerSettings
from services.policies import GaussianLinearPolicy, ParameterExploringPolicy, from_params, gaussian_params, user_theta
from services.world_control.tasks import TaskCatalog

#: The upper-bound arm (issue 38): each lifelong learner fed the family report's θ*_t as every task's trained
#: policy (never trained), so that its starts show what the family allows a basis built online to reach.
FED = ("pg-ella-fed", "lpg-ftw-fed")
METHODS = ("scratch", "zero", "previous", "mean", "single-best", "regression", "pg-ella", "lpg-ftw", "oracle", *FED)
LIFELONG = ("pg-ella", "lpg-ftw")
#: The methods whose start is set from outside the learner (`_start`): they run in process only.
OUTSIDE_STARTS = ("single-best", "regression")


@dataclass(frozen=True)
class Study:
    """A study's tasks (`family`'s catalog of seed `catalog_seed`), the features its policies use, whether
    its trajectories carry their task's descriptor, and the stream its chains draw episodes from."""

    family: str
    catalog_seed: int
    features: str
    descriptors: bool
    stream: int

    def task(self, index: int) -> TaskSpec:
        return _catalog(self.family, self.catalog_seed).get(index)


@functools.cache
def _catalog(family: str, seed: int) -> TaskCatalog:
    return TaskCatalog(seed=seed, family=family)


STUDIES = {
    "friction": Study("skid", 0, DEFAULT_FEATURES, descriptors=False, stream=77),
    "family": Study("rescue", 0, RICH.name, descriptors=True, stream=78),
}


def family_task(index: int) -> TaskSpec:
    """Task `index` of the rescue catalog the family report tuned (with its descriptor)."""
    return STUDIES["family"].task(index)


@dataclass(frozen=True)
class ChainJob:
    """One chain. tasks: task indices of the study's catalog, in the order met; budget: trajectories a task
    (with `criterion`, the cap); learner: the lifelong
    learner's settings beyond k and base (PGELLAConfig or LPGFTWConfig fields: observe_tasks, zero_shot,
    ...); pg: PGConfig fields over the base learner's defaults; single_best: the family's single best θ
    (2, n) (``single-best``); oracle: θ*_t per task of `tasks`, in order (``oracle``); log: a CSV path the
    chain appends one row per episode to (None: no log); criterion: train a task to criterion (`_train_task`):
    until its deterministic policy succeeds on at least this share of `n_check` check starts, checked at 0
    trajectories and every `check_every` after (None: every task takes the whole budget)."""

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
    study: Literal["friction", "family"] = "family"
    log: str | None = None
    criterion: float | None = None
    check_every: int = 10
    n_check: int = 10

    def __post_init__(self) -> None:
        if self.method not in METHODS or self.base not in LIFELONG_BASES:
            raise ValueError(f"method must be one of {METHODS} and base one of {LIFELONG_BASES}")
        if self.study not in STUDIES:
            raise ValueError(f"study must be one of {', '.join(STUDIES)}, got {self.study!r}")
        if self.budget < self.eval_every or self.budget % self.eval_every:
            raise ValueError(f"budget ({self.budget}) must be a positive multiple of eval_every ({self.eval_every})")
        if (self.method == "single-best") != (self.single_best is not None):
            raise ValueError("single_best is the single-best method's θ, and only its")
        if self.method in ("oracle", *FED) and (self.oracle is None or len(self.oracle) != len(self.tasks)):
            raise ValueError(f"{self.method} needs θ*_t for each of its tasks")
        checks_fit = self.criterion is None or (1 <= self.check_every <= self.budget and self.n_check >= 1)
        if self.criterion is not None and not (0 < self.criterion <= 1 and checks_fit):
            got = f"{self.criterion}, {self.check_every} (budget {self.budget}), {self.n_check}"
            raise ValueError(
                f"criterion must be in (0, 1] with 1 <= check_every <= budget (the cap) and n_check >= 1, got {got}"
            )

    @property
    def name(self) -> str:
        return f"{self.method}/{self.base}{self.variant}/seed{self.seed}"


def pg_config(job: ChainJob) -> PGConfig:
    """The base learner's settings: its defaults, the study's features (the family's without the mirror),
    θ_u for a new task (θ = 0 for ``zero``), naive transfer for ``previous`` and ``mean``, then the job's own."""
    defaults = {"enac": ENAC.default_config, "pgpe": PGPE.default_config, "cma-es": CMAES.default_config}.get(
        job.base, PGConfig()
    )
    study = STUDIES[job.study]
    own = {"initial": "zero" if job.method == "zero" else "user",
           "transfer": job.method if job.method in ("previous", "mean") else "none"}  # fmt: skip
    if study.features != DEFAULT_FEATURES:
        own.update(features=study.features, mirror=False)
    return PGConfig.from_dict({**own, **job.pg}, defaults)


def settings(job: ChainJob) -> LearnerSettings:
    """The chain's learner, as one typed object: in process it makes the learner, over the services it is the
    learner's --config file."""
    pg, method = pg_config(job), job.method.removesuffix("-fed")
    if method == "pg-ella":
        return LearnerSettings("pg-ella", PGELLAConfig(k=job.k, base=job.base, pg=pg, **job.learner))
    if method == "lpg-ftw":
        return LearnerSettings("lpg-ftw", LPGFTWConfig(k=job.k, base=job.base, pg=pg, **job.learner))
    return LearnerSettings(job.base, pg)


def published(learner, task: int, descriptor: tuple[float, ...]) -> GaussianLinearPolicy | ParameterExploringPolicy:
    """The policy an agent's query for `task`, carrying its descriptor, is answered with (LearnerCore.policy)."""
    ask = getattr(learner, "zero_shot_params", None)
    params = ask(task, 0, descriptor) if ask and descriptor else learner.policy_params(task, 0)
    return from_params(params)


def modelled_theta(learner, task: int) -> np.ndarray | None:
    """A lifelong learner's θ of `task` as its basis has it (L s_t), None for the others or a task not coded."""
    if isinstance(learner, LPGFTWLearner):
        return learner.theta(task) if task in learner.codes else None
    if isinstance(learner, PGELLALearner):
        return learner.theta(task) if task in learner.modelled_tasks() else None
    return None


class _Chain:
    """One chain's environments, evaluation starts, generator and log."""

    def __init__(self, job: ChainJob):
        self.job, self.study, self.seeds = job, STUDIES[job.study], evaluation_seeds(job.n_eval)
        self.check_seeds = check_seeds(job.n_check)
        self.check_episodes = 0
        first = self.study.task(job.tasks[0])
        self.train_env = make_env(first, EnvConfig(reward=job.reward))  # type: ignore[arg-type]
        self.eval_env = make_env(first)  # evaluation: the paper's reward, success within the time limit
        self.rng = np.random.default_rng(np.random.SeedSequence([job.seed, self.study.stream]))
        self.log = EpisodeLog(job.log) if job.log else None
        self.episode = 0

    def descriptor(self, spec: TaskSpec) -> tuple[float, ...]:
        return spec.descriptor if self.study.descriptors else ()

    def evaluate(self, policy, task: int, n: int, position: int, curve: bool = True) -> Evaluation:
        """The deterministic policy (a published policy, or θ on the study's features) on the starts; a point
        of the task's curve goes to the episode log (Update and Final do not: a chain over the services
        logs its curves alone, and the log's rows at a task's last count are its Tune's)."""
        if isinstance(policy, GaussianLinearPolicy | ParameterExploringPolicy):
            policy = policy.deterministic()  # (evaluate runs the mean either way)
        else:
            policy = GaussianLinearPolicy(np.asarray(policy), features=self.study.features)
        e = evaluate(self.eval_env, policy, task, self.seeds)
        if self.log and curve:
            self.log.evaluation(self.job.name, self.job.method, self.job.seed, task, n, e, position)
        return e

    def check(self, policy, task: int) -> float:
        """A train-to-criterion check: the published policy's success rate on the check starts (a stream no
        report uses; counted apart from training trajectories and from the report's evaluations)."""
        self.check_episodes += len(self.check_seeds)
        return evaluate(self.eval_env, policy.deterministic(), task, self.check_seeds).success_rate

    def rollout(self, learner, spec: TaskSpec):
        """One episode of the task's published policy (carrying its descriptor), not yet given to the learner."""
        return self.run(published(learner, spec.index, self.descriptor(spec)), spec)

    def run(self, policy, spec: TaskSpec):
        """One training episode of `policy` on the task (a trajectory carrying its descriptor)."""
        tag = EpisodeTag(episode=self.episode, seq=self.episode, task=spec.index, source="learned",
                         version=self.episode)  # fmt: skip
        descriptor = self.descriptor(spec)
        trajectory = rollout(self.train_env, policy, self.rng, tag, int(self.rng.integers(2**62)))
        self.episode += 1
        return trajectory.model_copy(update={"task_descriptor": descriptor}) if descriptor else trajectory

    def train(self, learner, spec: TaskSpec, n: int, position: int) -> None:
        """One learned trajectory of the task's published policy into `consume`."""
        trajectory = self.rollout(learner, spec)
        learner.consume(trajectory)
        if self.log:
            self.log.training(self.job.name, self.job.method, self.job.seed, spec.index, n, trajectory, position)

    def close(self) -> None:
        self.train_env.core.close()
        self.eval_env.core.close()
        if self.log:
            self.log.close()


def _start(learner, job: ChainJob, spec: TaskSpec, tuned: dict[int, tuple]) -> None:
    """Give the task the start of a method that sets it from outside the learner (through `adopt`)."""
    if job.method == "single-best":
        theta = np.array(job.single_best)
    elif job.method == "regression" and len(tuned) >= 2:
        known = list(tuned.values())
        predict = descriptor_regression(np.array([m for m, _ in known]), np.array([th for _, th in known]))
        theta = predict(np.array(spec.descriptor))
    else:
        return
    sigma, features = np.array(learner.config.sigma_init), learner.config.features
    learner.adopt(gaussian_params(learner.name, spec.index, 0, GaussianLinearPolicy(theta, sigma, features=features)))


def run_chain(job: ChainJob) -> dict:
    """Train the chain; returns {job, tasks: [per-task record], final: [per-task Final, in chain order]}, and
    for a lifelong learner `basis` (its final L, singular values, effective rank)."""
    chain = _Chain(job)
    try:
        if job.method == "oracle":
            return _oracle(job, chain)
        if job.method in FED:
            return _fed(job, chain)
        learner, records, tuned = settings(job).make(), [], {}
        for position, index in enumerate(job.tasks):
            spec = chain.study.task(index)
            chain.train_env.set_task(spec)
            chain.eval_env.set_task(spec)
            _start(learner, job, spec, tuned)
            descriptor = chain.descriptor(spec)
            start = published(learner, index, descriptor)
            record = {"position": position, "task": index, "name": spec.name,
                      **_train_task(chain, learner, spec, position, start)}  # fmt: skip
            theta = np.array(published(learner, index, descriptor).theta)
            tuned[index] = (spec.descriptor, theta)
            record.update(start_theta=np.asarray(start.theta).tolist(), theta=theta.tolist())
            if isinstance(learner, LPGFTWLearner) and learner.config.fold_rollouts:  # the authors' fold data
                record["fold_episodes"] = learner.config.fold_rollouts
                rollouts = [chain.rollout(learner, spec) for _ in range(learner.config.fold_rollouts)]
                learner.end_task(index, bool(record.get("solved", True)), rollouts)
            elif isinstance(learner, LPGFTWLearner | PGELLALearner):  # (fold = solved: the verdict decides)
                learner.end_task(index, bool(record.get("solved", True)))
            model = modelled_theta(learner, index)
            if model is not None:
                record["update"] = asdict(chain.evaluate(model, index, job.budget, position, curve=False))
                record["update_theta"] = np.asarray(model).tolist()
            records.append(record)
        out = {"job": job_dict(job), "tasks": records, "final": _final(learner, job, chain, records)}
        if job.log and job.method in LIFELONG:  # the learner as the chain left it (the demo restores one)
            algorithms.save(learner, checkpoint_path(job))
        if job.method in LIFELONG:
            L = learner.model.L if isinstance(learner, PGELLALearner) else learner.basis.L
            out["basis"] = {"L": L.tolist(), "singular_values": np.linalg.svd(L, compute_uv=False).tolist(),
                            "effective_rank": effective_rank(L)}  # fmt: skip
        return out
    finally:
        chain.close()


def _train_task(chain: _Chain, learner, spec: TaskSpec, position: int, start) -> dict:
    """Train one task: {at, curve} (the report's evaluations at 0, eval_every, ... trajectories), and with a
    criterion {checks: [[n, success], ...], solved, trajectories, check_episodes}. A task that meets the
    criterion stops there: its Tune is evaluated on the report's starts at that count (a lucky check does
    not make it), and since its policy no longer changes, the rest of its curve up to the cap is that Tune."""
    job, index, descriptor = chain.job, spec.index, chain.descriptor(spec)
    curve, at, checks, n = [], [], [], 0
    checked = chain.check_episodes
    # a learner that may fall back from its basis to θ_u hears of θ_u's success on the same check starts
    falls_back = job.criterion is not None and getattr(learner.config, "fallback", False)
    user = (
        chain.check(GaussianLinearPolicy(user_theta(chain.study.features), features=chain.study.features), index)
        if falls_back
        else None
    )
    while True:
        evaluated, checked_now = n % job.eval_every == 0, job.criterion is not None and n % job.check_every == 0
        if evaluated or checked_now:
            policy = start if n == 0 else published(learner, index, descriptor)
        if evaluated:
            curve.append(chain.evaluate(policy, index, n, position))
            at.append(n)
        if checked_now:
            checks.append([n, chain.check(policy, index)])
            if checks[-1][1] >= job.criterion:
                break
            if falls_back:
                learner.observe_check(index, checks[-1][1], user)
        if n == job.budget:
            break
        chain.train(learner, spec, n, position)
        n += 1
    if job.criterion is None:
        return {"at": at, "curve": [asdict(e) for e in curve]}
    if at[-1] != n:  # Tune at the count it stopped at, on the report's starts
        curve.append(chain.evaluate(published(learner, index, descriptor), index, n, position))
        at.append(n)
    if n < job.budget:
        curve.append(curve[-1])
        at.append(job.budget)
    solved = checks[-1][1] >= job.criterion
    return {"at": at, "curve": [asdict(e) for e in curve], "checks": checks, "solved": solved, "trajectories": n,
            "check_episodes": chain.check_episodes - checked}  # fmt: skip


def checkpoint_path(job: ChainJob) -> Path:
    """Where a lifelong chain with a log writes its final learner: beside the log, `NNNN.learner.npz`."""
    return Path(job.log).with_suffix(".learner.npz")  # type: ignore[arg-type]


def _final(learner, job: ChainJob, chain: _Chain, records: list[dict]) -> list[dict]:
    """Every task's policy after the last task: the lifelong learners' L s_t re-evaluated, the others' Tune."""
    out = []
    for r in records:
        model = modelled_theta(learner, r["task"])
        if job.method not in (*LIFELONG, *FED) or model is None:
            out.append({"task": r["task"], **r["curve"][-1]})
            continue
        chain.eval_env.set_task(chain.study.task(r["task"]))
        e = chain.evaluate(model, r["task"], job.budget, r["position"], curve=False)
        out.append({"task": r["task"], "theta": np.asarray(model).tolist(), **asdict(e)})
    return out


#: Rollouts of θ*_t (the Gaussian policy at σ_init) a fed learner estimates each task's curvature from, as
#: `sarl basis` does.
FED_ROLLOUTS = 3


def _fed(job: ChainJob, chain: _Chain) -> dict:
    """The upper-bound arm: per task, Start is what the learner's basis of the θ* fed so far gives it (its
    zero-shot start), Tune is θ*_t's own figure, and the task's θ*_t is then fed in (`feed`) and Update
    evaluated; Final after the last, as for the learners that train."""
    learner, records = settings(job).make(), []
    sigma = np.array(learner.config.pg.sigma_init)
    for position, (index, star) in enumerate(zip(job.tasks, job.oracle, strict=True)):
        spec, theta = chain.study.task(index), np.array(star)
        chain.train_env.set_task(spec)
        chain.eval_env.set_task(spec)
        start = published(learner, index, chain.descriptor(spec))
        curve = [chain.evaluate(start, index, 0, position), chain.evaluate(theta, index, job.budget, position)]
        expert = GaussianLinearPolicy(theta, sigma, features=chain.study.features)
        learner.feed(index, theta, [chain.run(expert, spec) for _ in range(FED_ROLLOUTS)])
        record = {"position": position, "task": index, "name": spec.name, "at": [0, job.budget], "theta": star,
                  "curve": [asdict(e) for e in curve], "start_theta": np.asarray(start.theta).tolist()}  # fmt: skip
        model = modelled_theta(learner, index)
        if model is not None:
            record["update"] = asdict(chain.evaluate(model, index, job.budget, position, curve=False))
        records.append(record)
    return {"job": job_dict(job), "tasks": records, "final": _final(learner, job, chain, records)}


def _oracle(job: ChainJob, chain: _Chain) -> dict:
    """θ*_t on each task's evaluation starts: every figure of the record is that one evaluation."""
    records = []
    for position, (index, theta) in enumerate(zip(job.tasks, job.oracle, strict=True)):
        spec = chain.study.task(index)
        chain.eval_env.set_task(spec)
        e = asdict(chain.evaluate(np.array(theta), index, 0, position))
        records.append({"position": position, "task": index, "name": spec.name, "at": [0, job.budget],
                        "curve": [e, e], "theta": theta, "update": e})  # fmt: skip
    return {"job": job_dict(job), "tasks": records, "final": [{"task": r["task"], **r["update"]} for r in records]}


def job_dict(job: ChainJob) -> dict:
    """The job as JSON, with its name (the oracle's and the single best θ left out)."""
    d = asdict(job)
    d["name"] = job.name
    d.pop("single_best")
    d.pop("oracle")
    return d
