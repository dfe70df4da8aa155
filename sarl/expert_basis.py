"""The rescue family's expert basis: PG-ELLA fit to the family report's tuned tasks, the basis `make demo`'s
unseen task starts from (docs/lifelong.md, "The expert basis").

PG-ELLA (Bou Ammar et al., ICML 2014) reads each task as (α_t, Γ_t): its single-task optimum and the
curvature of its objective there. The family report (`results/family`, docs/family.md) holds such optima:
θ*_t of 40 tasks, each at 90% or more on its evaluation starts. `build` takes them in index order and, per
task, estimates Γ_t from `episodes` rollouts of θ*_t (the Gaussian policy at σ_init, on training starts
drawn from the seeded generator; PG-ELLA's Γ of those episodes), folds (α_t = θ*_t, Γ_t) into L (the
model's own update, eqs. 2-5 of docs/pgella.md) and records the task's descriptor for the zero-shot map.
What comes out is a learner checkpoint (`sarl learner --restore DIR`): PG-ELLA on the rich features with
PGPE as its base learner, as the family study runs it, whose zero-shot start for a task it never met is
L s̃(m) from that task's descriptor.

The basis is made from the report's experts, not learned by the demo: it stands for a fleet that has
already solved those 40 tasks.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sarl.experiments.chains import family_task
from sarl.experiments.lifelong_family import FAMILY_REPORT, family_report
from sarl.in_process import make_env
from services.agent.rollout import EpisodeTag, rollout
from services.environment.config import EnvConfig
from services.features import RICH
from services.learner.core import LearnerCore
from services.learner.gaussian_pg import PGConfig
from services.learner.pg_ella import PGELLAConfig, PGELLALearner
from services.learner.pg_ella_basis import gaussian_hessian, to_vec
from services.learner.pgpe import PGPE
from services.policies import GaussianLinearPolicy

#: Where the committed expert basis lives (made by `sarl basis`, read by `make demo`).
EXPERT_BASIS = Path(__file__).resolve().parents[1] / "results" / "family-basis"
#: The basis sarl learned online (docs/lifelong.md, "What the demo restores"): PG-ELLA's final learner on order 0
#: of the criterion study, as a checkpoint directory (`sarl basis --learned`), with its gate on the unseen task.
RESULTS = Path(__file__).resolve().parents[1] / "results"
LEARNED_CHAIN = RESULTS / "lifelong-family-criterion" / "episodes" / "0011.learner.npz"
LEARNED_BASIS = RESULTS / "learned-basis"


def expert_config(k: int = 3) -> PGELLAConfig:
    """PG-ELLA as the family study runs it: PGPE base, rich features, no mirror, zero-shot on."""
    pg = PGConfig.from_dict({"features": RICH.name, "mirror": False}, PGPE.default_config)
    return PGELLAConfig(k=k, base="pgpe", pg=pg)


def build(report: Path = FAMILY_REPORT, k: int = 3, episodes: int = 3, seed: int = 0) -> PGELLALearner:
    """PG-ELLA fit to the report's θ*_t (module docstring); same arguments, same learner."""
    stars, _ = family_report(report)
    learner = PGELLALearner(expert_config(k))
    sigma = np.array(learner.config.pg.sigma_init)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 79]))
    env = make_env(family_task(min(stars)), EnvConfig(reward="exit"))
    try:
        for task in sorted(stars):
            spec = family_task(task)
            env.set_task(spec)
            theta = np.array(stars[task])
            policy = GaussianLinearPolicy(theta, sigma, features=RICH.name)
            features, returns = [], []
            for i in range(episodes):
                tag = EpisodeTag(episode=i, seq=i, task=task, source="learned", version=0)
                t = rollout(env, policy, rng, tag, int(rng.integers(2**62)))
                features.append(RICH(RICH.trajectory_inputs(t)[: len(t.rewards)]))
                returns.append(float(np.sum(t.rewards)) / max(len(t.rewards), 1))
            hessian = gaussian_hessian(features, np.array(returns), sigma)
            learner.model.observe(task, to_vec(theta), hessian)
            learner.alpha[task] = to_vec(theta)
            learner.warm_started.add(task)
            learner.descriptors[task] = np.array(spec.descriptor)
    finally:
        env.core.close()
    return learner


def write(out: Path, learner: PGELLALearner) -> Path:
    """`learner` as a learner checkpoint directory at `out` (PG-ELLA active); returns `out`."""
    core = LearnerCore("pg-ella", {"pg-ella": {"config": learner.config}})
    core.instances["pg-ella"] = learner
    core.tasks_seen = set(learner.model.tasks)
    core.checkpoint(out)
    return out


def from_chain(path: Path) -> PGELLALearner:
    """The PG-ELLA learner a lifelong chain left (`chains.checkpoint_path`); ValueError naming the file and
    what it holds when that is not PG-ELLA."""
    from services.learner import algorithms

    learner = algorithms.load(path)
    if not isinstance(learner, PGELLALearner):
        raise ValueError(f"{path} holds a {type(learner).__name__}; the demo restores a PG-ELLA basis")
    return learner


def gate(learner: PGELLALearner, task: int, n: int, reward: str, margin: float) -> dict:
    """The demo's unseen-task figures of a basis, in process, on the demo's `n` evaluation starts: its
    zero-shot start from the task's descriptor, θ_u and the mean θ (success rates), and whether the start
    beats both by `margin` (the demo's: `demo_unseen.START_GAIN`)."""
    from services.agent.evaluation import evaluate, evaluation_seeds
    from services.policies import from_params, user_theta

    spec = family_task(task)
    env = make_env(spec, EnvConfig(reward=reward))
    seeds, features = evaluation_seeds(n), learner.config.pg.features
    try:
        start = from_params(learner.zero_shot_params(task, 0, tuple(spec.descriptor))).deterministic()
        rate = lambda policy: evaluate(env, policy, task, seeds).success_rate  # noqa: E731
        out = {"task": task, "starts": n, "tasks_in_basis": learner.model.T, "start": rate(start),
               "pi_u": rate(GaussianLinearPolicy(user_theta(features), features=features)),
               "mean_theta": rate(GaussianLinearPolicy(mean_theta(learner), features=features))}  # fmt: skip
    finally:
        env.core.close()
    out["holds"] = min(out["start"] - out["pi_u"], out["start"] - out["mean_theta"]) >= margin
    return out


def mean_theta(learner: PGELLALearner) -> np.ndarray:
    """The mean of the basis tasks' own θ (2, n): the naive-transfer start a new task would get."""
    return np.mean([learner.alpha[t] for t in learner.model.tasks], axis=0).reshape(2, -1)
