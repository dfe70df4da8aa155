"""`sarl experiment zero-shot`: how well each zero-shot map starts a task from its descriptor, given a basis
of good policies (docs/lifelong.md, "Zero-shot").

For each task t of the family report (`results/family`, its tuned θ*): a basis L of k directions and the
codes of the *other* tasks' θ* (their mean θ̄ plus an SVD of the centred rest), the code s̃ of t from its
descriptor by each map of `services.learner.descriptors` (``regression``, TaDeLL's ``dictionary``), and
θ̃ = θ̄ + L s̃ on the task's evaluation starts; beside it the ridge regression from the descriptor straight
to the full θ (the family report's baseline) and the task's own θ* (the oracle), on the same starts. This is
the zero-shot start of a lifelong learner whose earlier tasks were learned to their θ*: an upper bound of
what the study's learners can start from, and the measurement behind the default map.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from sarl.experiments import stats
from sarl.experiments.chains import family_task
from sarl.experiments.episode_log import EpisodeLog
from sarl.experiments.family_headroom import descriptor_regression
from sarl.experiments.lifelong_family import FAMILY_REPORT, family_report
from sarl.experiments.runner import Experiment, Profile
from sarl.in_process import make_env
from services.agent.evaluation import evaluate, evaluation_seeds
from services.features import RICH
from services.learner.descriptors import ZERO_SHOT_MAPS, zero_shot_code
from services.policies import GaussianLinearPolicy


def settings(profile: Profile) -> dict:
    if profile.quick:
        return {"tasks": 2, "n_eval": 2, "ranks": [2]}
    return {"tasks": profile.tasks or 40, "n_eval": 20, "ranks": [2, 3]}


def held_out_starts(thetas: np.ndarray, descriptors: np.ndarray, t: int, ranks: list[int]) -> dict[str, np.ndarray]:
    """Task t's zero-shot θ̃ (shape of one θ) from the other tasks' θ (T, ...) and descriptors (T, p): per
    map and rank k, "<map> k=<k>"; and "theta regression" (descriptor → full θ, the report's baseline)."""
    rest = np.arange(len(thetas)) != t
    flat = thetas[rest].reshape(int(rest.sum()), -1)
    mean = flat.mean(axis=0)
    _, _, vt = np.linalg.svd(flat - mean, full_matrices=False)
    out = {}
    for k in ranks:
        L = vt[:k].T  # (d, k): the other tasks' k main directions
        codes = (flat - mean) @ L
        for how in ZERO_SHOT_MAPS:
            s = zero_shot_code(descriptors[rest], codes, descriptors[t], how=how)
            out[f"{how} k={k}"] = (mean + L @ s).reshape(thetas.shape[1:])
    out["theta regression"] = descriptor_regression(descriptors[rest], thetas[rest])(descriptors[t])
    return out


@dataclass(frozen=True)
class ZeroShotJob:
    """One task: each named θ (nested tuples) on its `n_eval` evaluation starts."""

    task: int
    thetas: tuple[tuple[str, tuple], ...]
    n_eval: int
    log: str | None = None


def jobs(profile: Profile) -> list[ZeroShotJob]:
    s = settings(profile)
    stars, _ = family_report()
    tasks = sorted(stars)
    thetas = np.array([stars[t] for t in tasks])
    descriptors = np.array([family_task(t).descriptor for t in tasks])
    as_tuple = lambda theta: tuple(map(tuple, np.asarray(theta).tolist()))  # noqa: E731 (hashable)
    out = []
    for i, t in enumerate(tasks[: s["tasks"]]):
        named = {"oracle": thetas[i], **held_out_starts(thetas, descriptors, i, s["ranks"])}
        out.append(ZeroShotJob(t, tuple((name, as_tuple(th)) for name, th in named.items()), s["n_eval"]))
    return out


def run_job(job: ZeroShotJob) -> dict:
    env = make_env(family_task(job.task))
    log = EpisodeLog(job.log) if job.log else None
    try:
        out = {}
        for name, theta in job.thetas:
            policy = GaussianLinearPolicy(np.array(theta), features=RICH.name)
            e = evaluate(env, policy, job.task, evaluation_seeds(job.n_eval))
            if log:
                log.evaluation(name, name, 0, job.task, 0, e)
            out[name] = asdict(e)
        return {"task": job.task, "success": {name: e["success_rate"] for name, e in out.items()}, "evaluations": out}
    finally:
        env.core.close()
        if log:
            log.close()


def analyze(results: list[dict], profile: Profile) -> dict:
    names = list(results[0]["success"])
    rates = {name: [r["success"][name] for r in results] for name in names}
    return {
        "settings": settings(profile),
        "family_report": str(FAMILY_REPORT.relative_to(FAMILY_REPORT.parents[2])),
        "tasks": results,
        "success": {name: stats.interval(v) for name, v in rates.items()},
        "below_50_share": {name: float(np.mean(np.array(v) < 0.5)) for name, v in rates.items()},
    }


def report(f: dict) -> str:
    s = f["settings"]
    lines = [
        "# Zero-shot starts from a basis of the other tasks' θ*",
        "",
        f"{len(f['tasks'])} tasks of the family report ({f['family_report']}), {s['n_eval']} evaluation starts "
        "each; for each task, a basis and codes from the other tasks' tuned θ* (leave one out). Success %, 95% "
        "intervals over tasks.",
        "",
        "| start | mean success % | tasks below 50% |",
        "|---|---|---|",
    ]
    for name, i in f["success"].items():
        lines.append(f"| {name} | {stats.fmt(i, 100)} | {f['below_50_share'][name]:.0%} |")
    lines += ["", f"Plots: {', '.join(f['plots'])}.", f"Took {f['seconds_this_run']:.0f} s this run."]
    return "\n".join(lines) + "\n"


def plots(f: dict, results: list[dict], out: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(f["success"])
    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.bar(names, [f["success"][n]["mean"] * 100 for n in names],
           yerr=[f["success"][n]["half"] * 100 for n in names], capsize=4)  # fmt: skip
    ax.set(ylabel="success % (held-out starts)", ylim=(0, 105))
    ax.tick_params(axis="x", labelrotation=30)
    fig.tight_layout()
    fig.savefig(out / "zero_shot.png", dpi=100)
    plt.close(fig)
    return ["zero_shot.png"]


EXPERIMENT = Experiment(
    "zero-shot",
    "each zero-shot map's start from a basis of the other tasks' θ* on the rescue family (leave one out)",
    1,
    jobs,
    run_job,
    analyze,
    report,
    plots,
)
