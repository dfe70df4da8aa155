"""`sarl experiment family`: the headroom of the `rescue` task family, measured before any lifelong learner
runs on it (docs/family.md; docs/experiments.md, "Family").

Jobs, one per sampled task: θ*_t by the search of `tuning.py` (its episodes counted), then θ*_t and θ_u on
the task's held-out evaluation starts. The analysis then runs, in worker processes:

- the cross-performance matrix J_j(θ*_i): every θ*_i on every task j (`matrix_starts` starts);
- the single best θ for the family: CMA-ES on the family's mean success from the best θ*_i;
- on every task, on its evaluation starts: the mean θ*, that single best θ, and a leave-one-out linear
  regression from the descriptor to θ* (fitted on the other tasks);
- the previous task's θ* in `orders` sampled orders (from the matrix);
- each factor's effect on its own: the mean θ* and θ_u on copies of the first tasks with only it on;
- the singular values of the stacked θ*: the share of their variance k = 1..6 directions carry.

`results.json` carries `targets`: each of the issue's four, its measured value, threshold and verdict.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import asdict, dataclass

import numpy as np

from sarl.experiments import stats
from sarl.experiments.episode_log import EpisodeLog
from sarl.experiments.family_headroom_report import plots, report
from sarl.experiments.runner import Experiment, Profile
from sarl.experiments.tuning import SearchBudget, structured_theta, tune
from sarl.in_process import make_env
from sarl.workers import default_workers, run_jobs
from services.agent.evaluation import evaluate, evaluation_seeds
from services.features import RICH
from services.policies import GaussianLinearPolicy, user_theta
from services.world_control.rescue_family import descriptor
from services.world_control.tasks import TaskCatalog

FAMILY, CATALOG_SEED, FIRST = "rescue", 0, 6
#: The factors whose effect is measured one at a time: each a group of TaskSpec fields kept from the task.
FACTOR_GROUPS: dict[str, tuple[str, ...]] = {
    "ground": ("mu1", "mu2", "patches"),
    "worn wheel": ("wheel_gain_left", "wheel_gain_right"),
    "bearing offset": ("bearing_offset",),
    "latency": ("latency_steps",),
    "payload": ("payload",),
    "time limit": ("time_limit",),
    "noise": ("noise_d", "noise_omega"),
    "visibility": ("visible_range", "dropout_rate", "dropout_steps"),
}
NEUTRAL = {"mu1": 100.0, "mu2": 50.0}  # the paper's task 1: saturated grip, the ground's "off"


def settings(profile: Profile) -> dict:
    quick = {"tasks": 3, "n_eval": 4, "matrix_starts": 2, "orders": 3, "effect_tasks": 2, "effect_starts": 2,
             "best_generations": 1, "best_popsize": 4, "best_starts": 1, "best_restarts": 1,
             "single_starts": 2}  # fmt: skip
    full = {"tasks": 40, "n_eval": 50, "matrix_starts": 5, "orders": 5, "effect_tasks": 10, "effect_starts": 10,
            "best_generations": 4, "best_popsize": 6, "best_starts": 2, "best_restarts": 2,
            "single_starts": len(SINGLE_STARTS)}  # fmt: skip
    out = quick if profile.quick else full
    return {**out, "tasks": profile.tasks or out["tasks"]}


def budget(profile: Profile) -> SearchBudget:
    if profile.quick:
        small = {"speeds": (0.2, 0.5), "turns": (3.0,), "creeps": (0.0,), "corrections": (-0.375, 0.0, 0.375),
                 "couplings": (-1.0, 1.0)}  # fmt: skip
        return SearchBudget(**small, refine=0.0, finalists=2, final_starts=2, generations=1, popsize=4, cma_starts=2)
    return SearchBudget()


def task(index: int):
    return TaskCatalog(seed=CATALOG_SEED, family=FAMILY).get(index)


@dataclass(frozen=True)
class TuneJob:
    index: int
    n_eval: int
    budget: SearchBudget
    log: str | None = None


def run_tune(job: TuneJob) -> dict:
    """θ*_t of one task, and θ*_t and θ_u on its evaluation starts."""
    spec, t0 = task(job.index), time.perf_counter()
    env, log = make_env(spec), EpisodeLog(job.log) if job.log else None
    try:
        tuned = tune(env, job.index, job.budget)
        seeds = evaluation_seeds(job.n_eval)
        star = evaluate(env, GaussianLinearPolicy(tuned.theta, features=RICH.name), job.index, seeds)
        pi_u = evaluate(env, GaussianLinearPolicy(user_theta(RICH.name), features=RICH.name), job.index, seeds)
        if log:
            log.evaluation("theta_star", "tuned", 0, job.index, tuned.episodes, star)
            log.evaluation("pi_u", "pi_u", 0, job.index, 0, pi_u)
        return {"task": job.index, "name": spec.name, "descriptor": list(descriptor(spec)),
                "spec": spec.model_dump(mode="json"),
                "theta": tuned.theta.tolist(), "structured": tuned.structured.tolist(),
                "search_episodes": tuned.episodes, "search_seconds": time.perf_counter() - t0,
                "theta_star": asdict(star), "pi_u": asdict(pi_u)}  # fmt: skip
    finally:
        env.core.close()
        if log:
            log.close()


def jobs(profile: Profile) -> list[TuneJob]:
    s, b = settings(profile), budget(profile)
    return [TuneJob(i, s["n_eval"], b) for i in range(FIRST, FIRST + s["tasks"])]


# ----------------------------------------------------------------------- the analysis's own jobs


def _evaluate_on(job: tuple[list, list[int], int, dict | None]) -> list[dict]:
    """θ on each of the tasks (each maybe with only some of its fields kept), `starts` evaluation starts."""
    theta, indices, starts, keep = job
    out, env = [], None
    try:
        for index in indices:
            spec = task(index)
            if keep is not None:  # a factor on its own: every other field at its default
                base = {**NEUTRAL, "index": spec.index, "name": spec.name, "arena_half_extent": spec.arena_half_extent}
                spec = type(spec)(**{**base, **{f: getattr(spec, f) for f in keep["fields"]}})
            if env is None:
                env = make_env(spec)
            env.set_task(spec)
            policy = GaussianLinearPolicy(np.array(theta), features=RICH.name)
            out.append(asdict(evaluate(env, policy, index, evaluation_seeds(starts))))
    finally:
        if env is not None:
            env.core.close()
    return out


def _mean_success(job: tuple[list, list[int], int]) -> float:
    theta, indices, starts = job
    return float(np.mean([e["success_rate"] for e in _evaluate_on((theta, indices, starts, None))]))


#: Single controllers the search for the family's best θ also starts from (k_v, k_ω, c): the high gains
#: among them, since one θ that turns fast near the target served 66.5% of the family while a search from
#: the θ*_i alone stayed at 46% (docs/family.md, "What was measured").
SINGLE_STARTS = tuple(itertools.product((0.5, 1.5, 3.0), (2.0, 6.0, 12.0), (0.0, 0.15)))


def _best_single(matrix: np.ndarray, thetas: np.ndarray, indices: list[int], s: dict) -> tuple[np.ndarray, int]:
    """The family's single best θ and the episodes its search ran: candidate starts (the θ*_i with the best
    row of the matrix, the mean θ*, the `SINGLE_STARTS` controllers) screened on one start of every task,
    then CMA-ES on the family's mean success (`best_starts` starts of every task a candidate) from each of
    the `best_restarts` best; the best θ any candidate scored wins."""
    import cma

    starts = [thetas[int(np.argmax(matrix.mean(axis=1)))], thetas.mean(axis=0)]
    starts += [structured_theta(v, w, 0.0, c) for v, w, c in SINGLE_STARTS[: s["single_starts"]]]
    workers = default_workers(len(starts))
    screen = run_jobs([(x.tolist(), indices, 1) for x in starts], _mean_success, workers)
    episodes = len(starts) * len(indices)
    best, best_score = starts[0].ravel(), -1.0
    for k in np.argsort(screen)[::-1][: s["best_restarts"]]:
        es = cma.CMAEvolutionStrategy(starts[k].ravel(), 0.1, {"popsize": s["best_popsize"], "verbose": -9,
                                      "maxiter": s["best_generations"], "seed": 1 + int(k)})  # fmt: skip
        while not es.stop():
            xs = es.ask()
            scores = run_jobs([(x.reshape(2, -1).tolist(), indices, s["best_starts"]) for x in xs], _mean_success,
                              default_workers(len(xs)))  # fmt: skip
            episodes += len(xs) * len(indices) * s["best_starts"]
            es.tell(xs, [-v for v in scores])
            for x, v in zip(xs, scores, strict=True):
                if v > best_score:
                    best, best_score = np.asarray(x), v
    return best.reshape(2, -1), episodes


def descriptor_regression(descriptors: np.ndarray, thetas: np.ndarray, ridge: float = 1e-3):
    """A ridge regression from the descriptor (p,) to θ, fitted on tasks' (descriptors (T, p), θ (T, ...)),
    the descriptor standardized on them (a factor they do not vary dropped), with a constant. Returns the
    predictor m -> θ (shape of one θ)."""
    flat = thetas.reshape(len(thetas), -1)
    mu, sd = descriptors.mean(axis=0), descriptors.std(axis=0)
    varies = sd > 1e-12 * (1.0 + np.abs(mu))
    x = np.column_stack([np.ones(len(flat)), (descriptors[:, varies] - mu[varies]) / sd[varies]])
    w = np.linalg.solve(x.T @ x + ridge * np.eye(x.shape[1]), x.T @ flat)

    def predict(m: np.ndarray) -> np.ndarray:
        row = np.concatenate([[1.0], (np.asarray(m, dtype=np.float64)[varies] - mu[varies]) / sd[varies]])
        return (row @ w).reshape(thetas.shape[1:])

    return predict


def _loo_regression(descriptors: np.ndarray, thetas: np.ndarray, ridge: float = 1e-3) -> np.ndarray:
    """Each task's θ predicted from its descriptor by `descriptor_regression` fitted on the other tasks."""
    out = []
    for t in range(len(thetas)):
        rest = np.arange(len(thetas)) != t
        out.append(descriptor_regression(descriptors[rest], thetas[rest], ridge)(descriptors[t]))
    return np.array(out)


def _previous(matrix: np.ndarray, orders: int) -> np.ndarray:
    """Per task: the mean over sampled orders (seeded) of the previous task's θ* on it (first tasks left out)."""
    rng, n = np.random.default_rng(2026), len(matrix)
    got: list[list[float]] = [[] for _ in range(n)]
    for _ in range(orders):
        order = rng.permutation(n)
        for prev, t in itertools.pairwise(order):
            got[t].append(matrix[prev, t])
    return np.array([np.mean(g) if g else np.nan for g in got])


def analyze(results: list[dict], profile: Profile) -> dict:
    s = settings(profile)
    results = sorted(results, key=lambda r: r["task"])
    indices = [r["task"] for r in results]
    thetas = np.array([r["theta"] for r in results])
    descriptors = np.array([r["descriptor"] for r in results])
    workers = default_workers(len(indices))
    rows = run_jobs([(th.tolist(), indices, s["matrix_starts"], None) for th in thetas], _evaluate_on, workers)
    matrix = np.array([[e["success_rate"] for e in row] for row in rows])  # [i, j]: θ*_i on task j
    mean_theta = thetas.mean(axis=0)
    best_theta, best_episodes = _best_single(matrix, thetas, indices, s)
    loo = _loo_regression(descriptors, thetas)
    candidates = {"mean_theta_star": [mean_theta] * len(indices), "best_single": [best_theta] * len(indices),
                  "regression": list(loo)}  # fmt: skip
    per_task = {name: run_jobs([(th.tolist(), [i], s["n_eval"], None) for th, i in zip(ths, indices, strict=True)],
                               _evaluate_on, workers) for name, ths in candidates.items()}  # fmt: skip
    previous = _previous(matrix, s["orders"])
    effects = _effects(mean_theta, indices[: s["effect_tasks"]], s["effect_starts"], workers)
    flat = thetas.reshape(len(thetas), -1)
    sv = np.linalg.svd(flat - flat.mean(axis=0), compute_uv=False)
    share = np.cumsum(sv**2) / max(float(np.sum(sv**2)), 1e-12)
    tasks = [
        {**r, **{name: runs[k][0] for name, runs in per_task.items()}, "previous_theta_star": float(previous[k]),
         "regression_theta": loo[k].tolist()}
        for k, r in enumerate(results)
    ]  # fmt: skip
    figures = {
        "settings": {**s, "budget": asdict(budget(profile)), "family": FAMILY, "catalog_seed": CATALOG_SEED},
        "tasks": tasks,
        "matrix": matrix.tolist(),
        "mean_theta_star": mean_theta.tolist(),
        "best_single_theta": best_theta.tolist(),
        "weights": int(thetas[0].size),
        "singular_values": sv.tolist(),
        "variance_explained": share[:6].tolist(),
        "effects": effects,
        "search": {
            "episodes_per_task": stats.interval([r["search_episodes"] for r in results]),
            "seconds_per_task": stats.interval([r["search_seconds"] for r in results]),
            "best_single_episodes": best_episodes,
        },
        "success": {
            key: stats.interval([t[key]["success_rate"] for t in tasks])
            for key in ("theta_star", "pi_u", "mean_theta_star", "best_single", "regression")
        },
    }
    figures["success"]["previous_theta_star"] = stats.interval([p for p in previous if np.isfinite(p)])
    figures["targets"] = targets(figures)
    return figures


def _effects(mean_theta: np.ndarray, indices: list[int], starts: int, workers: int) -> dict:
    """Per factor group: mean θ* and θ_u on copies of the tasks with only that factor on, mean success."""
    jobs_ = [(theta.tolist(), indices, starts, {"fields": fields})
             for fields in FACTOR_GROUPS.values() for theta in (mean_theta, user_theta(RICH.name))]  # fmt: skip
    runs = iter(run_jobs(jobs_, _evaluate_on, workers))
    out = {}
    for name in FACTOR_GROUPS:
        mean_runs, user_runs = next(runs), next(runs)
        out[name] = {"mean_theta_star": float(np.mean([e["success_rate"] for e in mean_runs])),
                     "pi_u": float(np.mean([e["success_rate"] for e in user_runs]))}  # fmt: skip
    return out


def targets(f: dict) -> dict:
    """The issue's targets: {name: {value, threshold, holds}}."""
    tasks = f["tasks"]
    below_half = lambda key: float(np.mean([t[key]["success_rate"] < 0.5 for t in tasks]))  # noqa: E731
    k4 = f["variance_explained"][min(3, len(f["variance_explained"]) - 1)]
    out = {
        "every_theta_star_at_least_90": (min(t["theta_star"]["success_rate"] for t in tasks), ">=", 0.9),
        "mean_theta_star_mean_success": (f["success"]["mean_theta_star"]["mean"], "<=", 0.6),
        "mean_theta_star_below_50_share": (below_half("mean_theta_star"), ">=", 0.5),
        "best_single_mean_success": (f["success"]["best_single"]["mean"], "<=", 0.6),
        "best_single_below_50_share": (below_half("best_single"), ">=", 0.5),
        "previous_theta_star_mean_success": (f["success"]["previous_theta_star"]["mean"], "<=", 0.6),
        "weights": (f["weights"], ">=", 10),
        "variance_in_4_directions": (k4, ">=", 0.9),
    }
    return {name: {"value": v, "threshold": th, "holds": bool(v >= th if op == ">=" else v <= th), "op": op}
            for name, (v, op, th) in out.items()}  # fmt: skip


EXPERIMENT = Experiment(
    "family",
    "the rescue family's headroom: θ* per task, the cross matrix, naive and regression baselines, rank",
    1,
    jobs,
    run_tune,
    analyze,
    report,
    plots,
)
