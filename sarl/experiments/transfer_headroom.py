"""`sarl experiment transfer-headroom`: θ_u, the per-task tuned controller and the mean of the tuned θ on
sampled `skid` tasks (`sarl.in_process.headroom`; docs/experiments.md). The mean tuned θ is naive transfer's
best case: what one controller for the whole family achieves."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from sarl.experiments import stats
from sarl.experiments.episode_log import EpisodeLog
from sarl.experiments.runner import Experiment, Profile
from sarl.in_process import HeadroomJob, headroom, make_env
from sarl.workers import run_jobs
from services.agent.evaluation import evaluate, evaluation_seeds
from services.policies import GaussianLinearPolicy
from services.world_control.tasks import TaskCatalog


@dataclass(frozen=True)
class HeadroomTask:
    task_index: int
    n_eval: int = 50
    tuning_starts: int = 10
    log: str | None = None


def _task(index: int):
    return TaskCatalog(seed=0, family="skid").get(index)


def run_headroom(job: HeadroomTask) -> dict:
    row = headroom(HeadroomJob(_task(job.task_index), job.n_eval, job.tuning_starts))
    if job.log:
        log = EpisodeLog(job.log)
        for name in ("pi_u", "tuned"):
            log.evaluation(name, name, 0, job.task_index, 0, row[name])
        log.close()
    return row


def _mean_theta_eval(job: tuple[int, list, int]) -> dict:
    index, theta, n_eval = job
    env = make_env(_task(index))
    try:
        return asdict(evaluate(env, GaussianLinearPolicy(np.array(theta)), index, evaluation_seeds(n_eval)))
    finally:
        env.core.close()


def _headroom_settings(profile: Profile) -> dict:
    return (
        {"tasks": 2, "n_eval": 3, "tuning_starts": 2}
        if profile.quick
        else {"tasks": 30, "n_eval": 50, "tuning_starts": 10}
    )


def headroom_jobs(profile: Profile) -> list[HeadroomTask]:
    s = _headroom_settings(profile)
    return [HeadroomTask(i, s["n_eval"], s["tuning_starts"]) for i in range(6, 6 + s["tasks"])]


def headroom_analyze(results: list[dict], profile: Profile) -> dict:
    s = _headroom_settings(profile)
    mean_theta = np.mean([r["tuned_theta"] for r in results], axis=0)
    evals = run_jobs([(r["task"], mean_theta.tolist(), s["n_eval"]) for r in results], _mean_theta_eval, workers=2)
    for r, e in zip(results, evals, strict=True):
        r["mean_tuned_theta"] = e
    hard = [r["pi_u"]["success_rate"] < 0.7 for r in results]
    solved = [r["tuned"]["success_rate"] >= 0.9 for r in results]
    return {
        "settings": s,
        "tasks": results,
        "mean_tuned_theta": mean_theta.tolist(),
        "tasks_pi_u_below_70": int(sum(hard)),
        "tasks_tuned_at_least_90": int(sum(solved)),
        "tasks_with_headroom": int(sum(h and v for h, v in zip(hard, solved, strict=True))),
        "mean_success": {
            k: stats.interval([r[k]["success_rate"] for r in results]) for k in ("pi_u", "tuned", "mean_tuned_theta")
        },
    }


def headroom_report(f: dict) -> str:
    n, m = len(f["tasks"]), f["mean_success"]
    lines = [
        "# Transfer headroom of the skid family",
        "",
        f"{n} sampled tasks (catalog seed 0), {f['settings']['n_eval']} held-out starts each. Tuned: the best "
        f"of a 4 × 3 grid of v = k_d d cos ω, v_ω = k_ω ω on {f['settings']['tuning_starts']} tuning starts.",
        "",
        "| measurement | figure |",
        "|---|---|",
        f"| tasks where θ_u succeeds on < 70% | {f['tasks_pi_u_below_70']} of {n} |",
        f"| tasks where the tuned controller succeeds on >= 90% | {f['tasks_tuned_at_least_90']} of {n} |",
        f"| both (transfer headroom) | {f['tasks_with_headroom']} of {n} |",
        f"| mean success: θ_u / tuned per task / mean tuned θ on every task | {stats.fmt(m['pi_u'], 100)}% / "
        f"{stats.fmt(m['tuned'], 100)}% / {stats.fmt(m['mean_tuned_theta'], 100)}% |",
        "",
        "| task | θ_u | tuned | mean tuned θ | tuned θ |",
        "|---|---|---|---|---|",
    ]
    for r in f["tasks"]:
        lines.append(
            f"| {r['name']} | {r['pi_u']['success_rate']:.0%} | {r['tuned']['success_rate']:.0%} | "
            f"{r['mean_tuned_theta']['success_rate']:.0%} | {np.round(r['tuned_theta'], 2).tolist()} |"
        )
    lines += ["", f"Plots: {', '.join(f['plots'])}.", f"Took {f['seconds_this_run']:.0f} s this run."]
    return "\n".join(lines) + "\n"


def headroom_plots(f: dict, results: list[dict], out: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = sorted(f["tasks"], key=lambda r: r["pi_u"]["success_rate"])
    x = np.arange(len(rows))
    fig, ax = plt.subplots(figsize=(9, 3.5))
    for offset, key in enumerate(("pi_u", "tuned", "mean_tuned_theta")):
        ax.bar(x + (offset - 1) * 0.27, [r[key]["success_rate"] * 100 for r in rows], 0.27, label=key)
    ax.set(xlabel="sampled task (sorted by θ_u's success)", ylabel="success %")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "headroom.png", dpi=100)
    plt.close(fig)
    return ["headroom.png"]


HEADROOM = Experiment(
    "transfer-headroom",
    "θ_u, tuned controllers and the mean tuned θ on 30 skid tasks",
    1,
    headroom_jobs,
    run_headroom,
    headroom_analyze,
    headroom_report,
    headroom_plots,
)
