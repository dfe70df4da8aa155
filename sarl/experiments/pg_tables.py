"""The paper's policy-gradient tables (docs/experiments.md):

- ``pg-learning-rates`` (its Table 1): REINFORCE from θ_u with the paper's fixed step (α_l, α_ω) for every
  pair of U×U, U = {1e-3, ..., 1e-8}, on each paper task; the score is the average cumulative reward over
  the 25 training episodes, as in the paper. π_u run for the same 25 episodes without learning stands
  beside it: a best pair that scores what π_u scores learned nothing.
- ``pg-vs-user`` (its Table 2): 400 episodes following π_u (cloned into θ), then 400 under the learned
  policy, through the agent's curriculum (`AgentRunner`, the `mix` stage's user episodes); mean reward and
  steps per phase, and the deterministic θ_u and final θ on held-out starts.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from sarl.experiments import stats
from sarl.experiments.episode_log import EpisodeLog
from sarl.experiments.runner import Experiment, Profile
from sarl.in_process import make_env
from services.agent.curriculum import Curriculum, Stage, UserPolicies
from services.agent.evaluation import evaluate, evaluation_seeds
from services.agent.rollout import EpisodeTag, rollout
from services.agent.runner import AgentRunner, InProcessLearner
from services.learner import algorithms
from services.learner.gaussian_pg import PG_SIGMA, PGConfig
from services.learner.grid_search import PAPER_GRID
from services.policies import THETA_USER, GaussianLinearPolicy, from_params
from services.world_control.tasks import paper_task

#: The paper's Table 1: average cumulative reward over 25 episodes with the best pair, tasks 1-5.
PAPER_TABLE_1 = {1: 77.84, 2: 87.60, 3: 51.12, 4: 77.32, 5: 78.32}
#: The paper's Table 2: (mean reward, mean steps) following π_u, then under the learned π.
PAPER_TABLE_2 = {"pi_u": (92.394, 16.198), "pi": (93.839, 17.088)}


@dataclass(frozen=True)
class RateJob:
    """alpha: the fixed step (α_l, α_ω), or None for π_u without learning."""

    task: int
    alpha: tuple[float, float] | None
    seed: int
    episodes: int = 25
    batch_size: int = 5
    log: str | None = None


def pair_name(alpha: tuple[float, float] | None) -> str:
    return "pi_u" if alpha is None else f"{alpha[0]:g},{alpha[1]:g}"


def run_rate(job: RateJob) -> dict:
    env = make_env(paper_task(job.task))
    log = EpisodeLog(job.log) if job.log else None
    name = pair_name(job.alpha)
    learner = None
    if job.alpha is not None:
        config = PGConfig(step_rule="fixed", alpha=job.alpha, initial="user", batch_size=job.batch_size)
        learner = algorithms.make("reinforce", config=config)
    try:
        rng = np.random.default_rng(np.random.SeedSequence([job.seed, job.task]))
        returns = []
        for n in range(job.episodes):  # π_u and every pair meet the same draws until the first update
            if learner is None:
                policy = GaussianLinearPolicy(THETA_USER, np.array(PG_SIGMA))
            else:
                policy = from_params(learner.policy_params(job.task, n))
            tag = EpisodeTag(episode=n, seq=n, task=job.task, source="learned")
            t = rollout(env, policy, rng, tag, int(rng.integers(2**62)))
            if learner is not None:
                learner.consume(t)
            returns.append(float(t.rewards.sum()))
            if log:
                log.training(name, "reinforce", job.seed, job.task, n, t)
        return {"task": job.task, "alpha": job.alpha, "seed": job.seed, "average_reward": float(np.mean(returns))}
    finally:
        env.core.close()
        if log:
            log.close()


def _rate_settings(profile: Profile) -> dict:
    if profile.quick:
        return {"tasks": (1, 3), "grid": (1e-3, 1e-6), "episodes": 5}
    return {"tasks": (1, 2, 3, 4, 5), "grid": PAPER_GRID, "episodes": 25}


def rate_jobs(profile: Profile) -> list[RateJob]:
    s = _rate_settings(profile)
    pairs = [None] + [(a, b) for a in s["grid"] for b in s["grid"]]
    return [RateJob(t, p, seed, s["episodes"]) for t in s["tasks"] for p in pairs for seed in range(profile.seeds)]


def rate_analyze(results: list[dict], profile: Profile) -> dict:
    s = _rate_settings(profile)
    tasks = {}
    for task in s["tasks"]:
        scores: dict[str, list[float]] = {}
        for r in results:
            if r["task"] == task:
                scores.setdefault(pair_name(r["alpha"]), []).append(r["average_reward"])
        grid = {k: float(np.mean(v)) for k, v in scores.items() if k != "pi_u"}
        best = max(grid, key=lambda k: grid[k])
        tasks[str(task)] = {
            "best_pair": best,
            "best": stats.interval(scores[best]),
            "pi_u": stats.interval(scores["pi_u"]),
            "best_minus_pi_u": stats.paired(scores[best], scores["pi_u"]),
            "paper": PAPER_TABLE_1[task],
            "grid": grid,
        }
    return {"settings": {**s, "grid": list(s["grid"])}, "tasks": tasks}


def rate_report(f: dict) -> str:
    s = f["settings"]
    lines = [
        "# REINFORCE learning rates per task (Table 1)",
        "",
        f"Every (α_l, α_ω) in U×U, U = {{{', '.join(f'{a:g}' for a in s['grid'])}}}; score: average cumulative "
        f"reward over {s['episodes']} training episodes from θ_u, {f['profile']['seeds']} seed(s). "
        "π_u: the same episodes without learning.",
        "",
        "| task | best (α_l, α_ω) | its score | π_u, no learning | best − π_u | paper's best |",
        "|---|---|---|---|---|---|",
    ]
    for task, t in f["tasks"].items():
        lines.append(
            f"| {task} | {t['best_pair']} | {stats.fmt(t['best'])} | {stats.fmt(t['pi_u'])} | "
            f"{stats.fmt(t['best_minus_pi_u'])} | {t['paper']:.2f} |"
        )
    lines += [
        "",
        "With the best pair picked from the same episodes it is scored on, the best of 36 noisy scores "
        "beats π_u by selection alone; the difference is learning only where it exceeds that.",
        "",
        f"Plots: {', '.join(f['plots'])}.",
        f"Took {f['seconds_this_run']:.0f} s this run.",
    ]
    return "\n".join(lines) + "\n"


def rate_plots(f: dict, results: list[dict], out: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grid = f["settings"]["grid"]
    tasks = list(f["tasks"])
    fig, axes = plt.subplots(1, len(tasks), figsize=(3.2 * len(tasks), 3), squeeze=False)
    for ax, task in zip(axes[0], tasks, strict=True):
        scores = f["tasks"][task]["grid"]
        m = np.array([[scores[f"{a:g},{b:g}"] for b in grid] for a in grid])
        im = ax.imshow(m, cmap="viridis")
        ax.set(title=f"task {task}", xlabel="α_ω", ylabel="α_l")
        ax.set_xticks(range(len(grid)), [f"{g:.0e}" for g in grid], fontsize=6, rotation=90)
        ax.set_yticks(range(len(grid)), [f"{g:.0e}" for g in grid], fontsize=6)
        fig.colorbar(im, ax=ax, shrink=0.8)
    fig.tight_layout()
    fig.savefig(out / "learning_rates.png", dpi=100)
    plt.close(fig)
    return ["learning_rates.png"]


# ------------------------------------------------------------------------------------ Table 2


@dataclass(frozen=True)
class UserJob:
    seed: int
    user_episodes: int = 400
    learned_episodes: int = 400
    n_eval: int = 50
    task: int = 1
    log: str | None = None


def run_user(job: UserJob) -> dict:
    env = make_env(paper_task(job.task))
    log = EpisodeLog(job.log) if job.log else None
    try:
        learner = algorithms.make("reinforce", config=PGConfig(initial="user"))
        total = job.user_episodes + job.learned_episodes
        stage = Stage(tasks=(job.task,), episodes_per_task=total, policy="mix", user_episodes=job.user_episodes)
        curriculum = Curriculum(stages=(stage,), default_algorithm="reinforce", seed=job.seed)
        runner = AgentRunner(env, curriculum, InProcessLearner(learner), lambda i: None, user=UserPolicies())
        episodes = []
        for n in range(total):
            t = runner.run_episode(job.task, stage, n)
            episodes.append((t.policy_source, float(t.rewards.sum()), int(t.horizon), bool(t.success)))
            if log:
                log.training(t.policy_source, "reinforce", job.seed, job.task, n, t)
        seeds = evaluation_seeds(job.n_eval)
        final = from_params(learner.policy_params(job.task, 0))
        return {
            "seed": job.seed,
            "episodes": episodes,
            "eval_pi_u": asdict(evaluate(env, GaussianLinearPolicy(THETA_USER), job.task, seeds)),
            "eval_final": asdict(evaluate(env, final, job.task, seeds)),
            "theta_final": np.asarray(final.theta).tolist(),
        }
    finally:
        env.core.close()
        if log:
            log.close()


def _user_settings(profile: Profile) -> dict:
    return {"user": 20, "learned": 20, "n_eval": 5} if profile.quick else {"user": 400, "learned": 400, "n_eval": 50}


def user_jobs(profile: Profile) -> list[UserJob]:
    s = _user_settings(profile)
    return [UserJob(seed, s["user"], s["learned"], s["n_eval"]) for seed in range(profile.seeds)]


def user_analyze(results: list[dict], profile: Profile) -> dict:
    def phase(source: str, column: int) -> dict:
        return stats.interval([np.mean([e[column] for e in r["episodes"] if e[0] == source]) for r in results])

    evals = {
        k: {q: stats.interval([r[k][q] for r in results]) for q in ("success_rate", "mean_return", "mean_steps")}
        for k in ("eval_pi_u", "eval_final")
    }
    return {
        "settings": _user_settings(profile),
        "pi_u": {"reward": phase("user", 1), "steps": phase("user", 2)},
        "pi": {"reward": phase("learned", 1), "steps": phase("learned", 2)},
        "evaluation": evals,
        "final_minus_pi_u_return": stats.paired(
            [r["eval_final"]["mean_return"] for r in results], [r["eval_pi_u"]["mean_return"] for r in results]
        ),
        "paper": PAPER_TABLE_2,
    }


def user_report(f: dict) -> str:
    s, p = f["settings"], f["paper"]
    ev = f["evaluation"]
    lines = [
        "# The learned policy against the user policy (Table 2)",
        "",
        f"Paper task 1: {s['user']} episodes following π_u (cloned into θ), then {s['learned']} under the "
        f"learned policy (REINFORCE), {f['profile']['seeds']} seeds, 95% t-intervals over seeds.",
        "",
        "| phase | mean reward | mean steps | paper reward | paper steps |",
        "|---|---|---|---|---|",
        f"| π_u (exploring) | {stats.fmt(f['pi_u']['reward'])} | {stats.fmt(f['pi_u']['steps'])} | "
        f"{p['pi_u'][0]} | {p['pi_u'][1]} |",
        f"| π (exploring) | {stats.fmt(f['pi']['reward'])} | {stats.fmt(f['pi']['steps'])} | {p['pi'][0]} | "
        f"{p['pi'][1]} |",
        "",
        f"Deterministic, {s['n_eval']} held-out starts: θ_u {stats.fmt(ev['eval_pi_u']['success_rate'], 100)}% "
        f"success, return {stats.fmt(ev['eval_pi_u']['mean_return'])}; the final θ "
        f"{stats.fmt(ev['eval_final']['success_rate'], 100)}%, return {stats.fmt(ev['eval_final']['mean_return'])}"
        f" (final − θ_u: {stats.fmt(f['final_minus_pi_u_return'])}).",
        "",
        f"Plots: {', '.join(f['plots'])}.",
        f"Took {f['seconds_this_run']:.0f} s this run.",
    ]
    return "\n".join(lines) + "\n"


def user_plots(f: dict, results: list[dict], out: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rewards = np.mean([[e[1] for e in r["episodes"]] for r in results], axis=0)
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.plot(rewards, alpha=0.3, label="reward, mean over seeds")
    ax.plot(stats.moving_average(rewards, 25), label="moving mean of 25")
    ax.axvline(f["settings"]["user"], color="black", lw=0.8, ls="--", label="π_u -> π")
    ax.set(xlabel="episode", ylabel="cumulative reward")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "reward.png", dpi=100)
    plt.close(fig)
    return ["reward.png"]


LEARNING_RATES = Experiment(
    "pg-learning-rates",
    "Table 1: REINFORCE's fixed learning rates, U×U per task",
    1,
    rate_jobs,
    run_rate,
    rate_analyze,
    rate_report,
    rate_plots,
)
VS_USER = Experiment(
    "pg-vs-user",
    "Table 2: 400 episodes of π_u, then 400 of the learned policy",
    5,
    user_jobs,
    run_user,
    user_analyze,
    user_report,
    user_plots,
)
