"""The paper's Q-learning figures (docs/experiments.md, "Q-learning"):

- ``q-user-policy`` (its Fig. 2): exploration p = 0.2 with the user policy in the mix (q = 0.65) against
  without (q = 0): cumulative reward and steps per training episode with moving averages, and the greedy
  policy's success on held-out starts every `eval_every` episodes; the episode where each converges.
- ``q-state-size`` (its Fig. 3): the 2-D state ([d], [ω]/12) against the 3-D one ([d], [β]/12, [ζ]/12),
  both with π_u in the mix.

Every episode is the agent's curriculum step (`AgentRunner.run_episode`: the p/q mix, the rollout) and the
learner's `consume`. The user policy is learned from 10 demonstrations of a scripted keyboard user.
Convergence: the first evaluation from which the greedy policy succeeds on >= 90% of the starts at every
later evaluation (None if it never settles there).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from sarl.experiments import stats
from sarl.experiments.episode_log import EpisodeLog
from sarl.experiments.runner import Experiment, Profile
from sarl.in_process import make_env, q_training
from services.agent.evaluation import evaluate, evaluation_seeds
from services.policies import RandomPolicy, from_params
from services.world_control.tasks import paper_task

CONVERGED = 0.9


@dataclass(frozen=True)
class QJob:
    label: str
    kind: str
    q_user: float
    seed: int
    episodes: int
    eval_every: int
    n_eval: int
    task: int = 1
    log: str | None = None


def run_q(job: QJob) -> dict:
    """Train Q-learning for `episodes` curriculum episodes; the greedy policy evaluated every `eval_every`."""
    env = make_env(paper_task(job.task))
    log = EpisodeLog(job.log) if job.log else None
    try:
        learner, runner, stage, demo = q_training(env, job.task, job.kind, job.q_user, job.seed, job.episodes)
        seeds = evaluation_seeds(job.n_eval)
        train, evals = [], []
        for n in range(job.episodes + 1):
            if n % job.eval_every == 0:
                e = evaluate(env, from_params(learner.policy_params(job.task, 0)).deterministic(), job.task, seeds)
                evals.append({**asdict(e), "at": n})  # `episodes` is the evaluation starts
                if log:
                    log.evaluation(job.label, job.label, job.seed, job.task, n, e)
            if n == job.episodes:
                break
            t = runner.run_episode(job.task, stage, n)
            train.append((float(t.rewards.sum()), int(t.horizon), bool(t.success)))
            if log:
                log.training(job.label, job.label, job.seed, job.task, n, t)
        pi_u = evaluate(env, demo, job.task, seeds)
        random = evaluate(env, RandomPolicy(mode="discrete"), job.task, seeds)
        return {"job": asdict(job), "train": train, "evals": evals, "pi_u": asdict(pi_u), "random": asdict(random)}
    finally:
        env.core.close()
        if log:
            log.close()


def convergence(evals: list[dict]) -> int | None:
    """The first evaluation's episode count from which every later greedy success is >= 90%."""
    found = None
    for e in reversed(evals):
        if e["success_rate"] < CONVERGED:
            break
        found = e["at"]
    return found


def _settings(profile: Profile) -> dict:
    if profile.quick:
        return {"episodes": 20, "eval_every": 10, "n_eval": 2, "window": 5}
    return {"episodes": 600, "eval_every": 100, "n_eval": 20, "window": 50}


def _jobs(configs: tuple[tuple[str, str, float], ...]):
    def jobs(profile: Profile) -> list[QJob]:
        s = _settings(profile)
        return [
            QJob(label, kind, q, seed, s["episodes"], s["eval_every"], s["n_eval"])
            for label, kind, q in configs
            for seed in range(profile.seeds)
        ]

    return jobs


def analyze(results: list[dict], profile: Profile) -> dict:
    s = _settings(profile)
    out: dict = {"settings": s, "configs": {}}
    for label in dict.fromkeys(r["job"]["label"] for r in results):
        runs = [r for r in results if r["job"]["label"] == label]
        rewards = np.array([[x[0] for x in r["train"]] for r in runs])
        steps = np.array([[x[1] for x in r["train"]] for r in runs])
        at = [e["at"] for e in runs[0]["evals"]]
        curve = [stats.interval([r["evals"][i]["success_rate"] for r in runs]) for i in range(len(at))]
        conv = [convergence(r["evals"]) for r in runs]
        settled = [c for c in conv if c is not None]
        out["configs"][label] = {
            "kind": runs[0]["job"]["kind"],
            "q_user": runs[0]["job"]["q_user"],
            "reward_moving_average": stats.moving_average(rewards.mean(axis=0), s["window"]).tolist(),
            "steps_moving_average": stats.moving_average(steps.mean(axis=0), s["window"]).tolist(),
            "greedy_at": at,
            "greedy_success": curve,
            "final_greedy_success": curve[-1],
            "convergence_episode": stats.interval(settled),
            "converged_seeds": len(settled),
            "convergence_by_seed": conv,
            "last_window_reward": stats.interval(rewards[:, -s["window"] :].mean(axis=1)),
            "last_window_steps": stats.interval(steps[:, -s["window"] :].mean(axis=1)),
            "pi_u_success": float(np.mean([r["pi_u"]["success_rate"] for r in runs])),
            "random_success": float(np.mean([r["random"]["success_rate"] for r in runs])),
        }
    return out


PAPER_NOTE = {
    "q-user-policy": "Paper (Fig. 2, 4,000 episodes): with and without π_u both converge after about 1,700 episodes.",
    "q-state-size": "Paper (Fig. 3): the 3-D state (with the world angles) against the 2-D one.",
}


def _report(name: str, title: str):
    def report(f: dict) -> str:
        s = f["settings"]
        lines = [
            f"# {title}",
            "",
            PAPER_NOTE[name],
            "",
            f"{f['profile']['seeds']} seeds, {s['episodes']} training episodes on paper task 1, the greedy "
            f"policy evaluated every {s['eval_every']} on {s['n_eval']} held-out starts; 95% t-intervals over "
            "seeds.",
            "",
            "| run | greedy success at the end | converged at episode (seeds) | reward, last "
            f"{s['window']} episodes | steps, last {s['window']} | π_u alone | random |",
            "|---|---|---|---|---|---|---|",
        ]
        for label, c in f["configs"].items():
            conv = c["convergence_episode"]
            conv_text = "never" if not c["converged_seeds"] else f"{stats.fmt(conv, digits=0)} ({c['converged_seeds']})"
            lines.append(
                f"| {label} | {stats.fmt(c['final_greedy_success'], 100)}% | {conv_text} | "
                f"{stats.fmt(c['last_window_reward'])} | {stats.fmt(c['last_window_steps'])} | "
                f"{c['pi_u_success']:.0%} | {c['random_success']:.0%} |"
            )
        lines += [
            "",
            "Converged: the first evaluation from which every later greedy success is >= 90%.",
            "π_u alone is the demonstration policy the mix draws on: a Q-learning figure at or below it "
            "is not learning beyond the user.",
            "",
            f"Plots: {', '.join(f['plots'])}.",
            f"Took {f['seconds_this_run']:.0f} s this run.",
        ]
        return "\n".join(lines) + "\n"

    return report


def plots(f: dict, results: list[dict], out: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    for label, c in f["configs"].items():
        x = np.arange(1, len(c["reward_moving_average"]) + 1)
        axes[0].plot(x, c["reward_moving_average"], label=label)
        axes[1].plot(x, c["steps_moving_average"], label=label)
        mean = np.array([i["mean"] for i in c["greedy_success"]]) * 100
        half = np.nan_to_num([i["half"] for i in c["greedy_success"]]) * 100
        axes[2].errorbar(c["greedy_at"], mean, yerr=half, label=label, capsize=3)
    w = f["settings"]["window"]
    axes[0].set(title=f"cumulative reward (moving mean of {w})", xlabel="episode")
    axes[1].set(title=f"steps per episode (moving mean of {w})", xlabel="episode")
    axes[2].set(title="greedy policy, held-out starts", xlabel="training episodes", ylabel="success %")
    for ax in axes:
        ax.legend()
    fig.tight_layout()
    fig.savefig(out / "curves.png", dpi=100)
    plt.close(fig)
    return ["curves.png"]


USER_POLICY = Experiment(
    name="q-user-policy",
    summary="Fig. 2: Q-learning with and without the user policy in the exploration mix",
    default_seeds=3,
    jobs=_jobs((("with π_u (q = 0.65)", "2d", 0.65), ("without π_u (q = 0)", "2d", 0.0))),
    run_job=run_q,
    analyze=analyze,
    report=_report("q-user-policy", "Q-learning with and without the user policy (Fig. 2)"),
    plots=plots,
)
STATE_SIZE = Experiment(
    name="q-state-size",
    summary="Fig. 3: Q-learning on the 2-D against the 3-D state",
    default_seeds=3,
    jobs=_jobs((("2-D state", "2d", 0.65), ("3-D state", "3d", 0.65))),
    run_job=run_q,
    analyze=analyze,
    report=_report("q-state-size", "Q-learning on the 2-D and the 3-D state (Fig. 3)"),
    plots=plots,
)
