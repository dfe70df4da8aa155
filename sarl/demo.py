"""`sarl demo` / `make demo`: the real system on a short lifelong PG-ELLA run over the five paper tasks, then
on a task of the rescue family the robot never met (`demo_unseen.py`).

The supervisor starts the router and every service with two robots (tb0, tb1: one pair per core); each
agent runs its curriculum below, and this process watches every episode's metrics with a progress bar.
Results go to `runs/<timestamp>/`: `run.mcap` (everything the robots did, ROS 2 messages: docs/recordings.md),
`run.rrd` (the live view's file with the view extra: `rerun run.rrd`, docs/view.md),
`metrics.csv` (one row per episode, evaluation episodes marked),
`checkpoint/` (the learner's state), `curricula/`, `learning_curve.png`, `summary.txt` and `summary.json`.

Curricula (PG-ELLA, REINFORCE as its base learner): tb0 learns task 3, the skidding task, from π_u (the
paper's schedule: 10 episodes following π_u, then learned ones); tb1 runs tasks 1 and 2 from π_u, then tasks
4 and 5, new to the learner and started from its shared basis. Every task is evaluated at its start and
its end: the deterministic policy on 50 held-out evaluation starts, beside θ_u on the same starts
(docs/learning.md). Task 3 is the one π_u fails (16% of the evaluation starts); the others it already solves.

The environments train under the `exit` reward option (docs/learning.md, "Reward options"): the paper's
reward, with an arena exit charged the steps it cut short, since under the paper's own a faster failure
pays on task 3. Success is the same test either way; the summary's returns are under this reward.

The unseen task's start, from the expert basis and its descriptor, must beat θ_u and the basis's mean θ by
30 points on the same starts and end at 90% or more (`summary.json`'s `unseen_task`); `sarl demo` exits
non-zero unless that holds and every task ends at 90%.
"""

from __future__ import annotations

import csv
import json
import time
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import numpy as np

from sarl.supervised_run import run_system, say
from schemas.messages import EpisodeMetrics
from services.agent.curriculum import Curriculum, Stage

FIELDS = (
    "episode",
    "task_index",
    "policy_source",
    "algorithm",
    "policy_version",
    "steps",
    "total_reward",
    "success",
    "final_d",
    "final_omega_deg",
    "distance_driven",
    "truncation_reason",
    "robot",
    "evaluation",
)


@dataclass(frozen=True)
class DemoPlan:
    """How long the demo runs: training episodes per task and evaluation starts per evaluation."""

    from_user: int = 20  # tasks 1 and 2: 10 following π_u, then learned
    skid: int = 250  # task 3: sarl bench learning takes REINFORCE past 90% by 100-200 trajectories in 3 seeds of 5
    others: int = 20  # tasks 4 and 5
    evaluate: int = 50
    user_episodes: int = 10
    reward: str = "exit"  # the environments' reward option (module docstring)
    seed: int = 0  # tb0's curriculum seed; tb1's is seed + 1; tb2's (the unseen task) seed + 2
    unseen_episodes: int = 20  # the unseen family task (demo_unseen.py); 0 leaves that part out
    basis: str = ""  # the checkpoint the unseen task starts from ("": the expert basis, sarl/expert_basis.py)


def demo_curricula(plan: DemoPlan = DemoPlan(), seed: int = 0) -> dict[str, Curriculum]:
    """The two robots' curricula (module docstring)."""
    n_user = min(plan.user_episodes, plan.from_user)

    def user_stage(task: int, n: int) -> Stage:
        return Stage(tasks=(task,), episodes_per_task=n, policy="mix", user_episodes=n_user, evaluate=plan.evaluate)

    def learned(tasks: tuple[int, ...], n: int) -> Stage:
        return Stage(tasks=tasks, episodes_per_task=n, policy="learned", evaluate=plan.evaluate)

    return {
        "tb0": Curriculum(seed=seed, default_algorithm="pg-ella", stages=(user_stage(3, plan.skid),)),
        "tb1": Curriculum(
            seed=seed + 1,
            default_algorithm="pg-ella",
            stages=(user_stage(1, plan.from_user), user_stage(2, plan.from_user), learned((4, 5), plan.others)),
        ),
    }


def write_csv(path: Path, metrics: list[EpisodeMetrics]) -> None:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(FIELDS)
        for m in sorted(metrics, key=lambda m: m.episode):
            w.writerow([getattr(m, k) for k in FIELDS])


def plot_learning_curve(path: Path, metrics: list[EpisodeMetrics], window: int = 10) -> None:
    """Per robot: training returns with a moving mean, and each task's evaluation success at start and end."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    robots = sorted({m.robot for m in metrics}) or ["tb0"]
    fig, axes = plt.subplots(2, len(robots), figsize=(6 * len(robots), 6.5), squeeze=False)
    colours = plt.cm.tab10(np.arange(10))
    for col, robot in enumerate(robots):
        ms = sorted((m for m in metrics if m.robot == robot), key=lambda m: m.episode)
        train = [m for m in ms if not m.evaluation]
        top, bottom = axes[0, col], axes[1, col]
        for t in sorted({m.task_index for m in train}):
            sel = [m for m in train if m.task_index == t]
            top.scatter(
                [m.episode for m in sel], [m.total_reward for m in sel], s=8, color=colours[t % 10], label=f"task {t}"
            )
        if len(train) >= window:
            ret = np.convolve([m.total_reward for m in train], np.ones(window) / window, "valid")
            top.plot([m.episode for m in train][window - 1 :], ret, color="black", lw=1.2, label=f"mean of {window}")
        for (task, phase), group in _evaluations(ms).items():
            x = np.mean([m.episode for m in group])
            marker = {"user": "x", "start": "o", "end": "*"}[phase]
            bottom.scatter([x], [np.mean([m.success for m in group])], marker=marker, s=70, color=colours[task % 10])
            bottom.annotate(f"{task} {phase}", (x, np.mean([m.success for m in group])), fontsize=7)
        top.set_title(f"{robot}: training episodes (return)")
        bottom.set_title("evaluation success, held-out starts (x θ_u, o start, * end)")
        bottom.set_ylim(-0.05, 1.08)
        bottom.set_xlabel("episode")
        top.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _evaluations(metrics: list[EpisodeMetrics]) -> dict[tuple[int, str], list[EpisodeMetrics]]:
    groups: dict[tuple[int, str], list[EpisodeMetrics]] = {}
    for m in metrics:
        if m.evaluation:
            groups.setdefault((m.task_index, m.evaluation), []).append(m)
    return groups


def _figures(group: list[EpisodeMetrics]) -> dict:
    return {
        "success": float(np.mean([m.success for m in group])),
        "return": float(np.mean([m.total_reward for m in group])),
        "path_m": float(np.mean([m.distance_driven for m in group])),
        "starts": len(group),
    }


def summary_figures(metrics: list[EpisodeMetrics]) -> dict[str, dict]:
    """Per task: θ_u's, the start policy's and the end policy's evaluation figures, and training episodes.
    A task that starts from π_u has its θ_u figures in its start evaluation (the same policy)."""
    groups = _evaluations(metrics)
    out = {}
    for task in sorted({m.task_index for m in metrics}):
        start, end = groups.get((task, "start")), groups.get((task, "end"))
        if not start or not end:
            continue
        from_user = start[0].policy_source == "user"
        user = start if from_user else groups.get((task, "user"), [])
        out[str(task)] = {
            "robot": start[0].robot,
            "starts_from": "π_u" if from_user else "PG-ELLA basis",
            "training_episodes": sum(1 for m in metrics if m.task_index == task and not m.evaluation),
            "pi_u": _figures(user) if user else None,
            "start": _figures(start),
            "end": _figures(end),
        }
    return out


def summarize(figures: dict[str, dict], reward: str = "paper") -> str:
    """The evaluation table, every line within 80 columns: per task its robot, where it started from, its
    training episodes and three cells of success / mean return (θ_u, the task's start, its end)."""
    lines = [
        "evaluation: deterministic policy, 50 held-out starts per task",
        f"cells: success / mean return ({reward} reward)",
        f"{'task':>4} {'robot':<5} {'starts from':<13} {'train':>6}  {'θ_u':<12}  {'start':<12}  end",
    ]
    for task, f in figures.items():

        def cell(x):
            return "-" if x is None else f"{x['success']:4.0%} /{x['return']:6.1f}"

        lines.append(
            f"{task:>4} {f['robot']:<5} {f['starts_from']:<13} {f['training_episodes']:>6}  "
            f"{cell(f['pi_u']):<12}  {cell(f['start']):<12}  {cell(f['end'])}"
        )
    return "\n".join(lines)


def run_demo(runs_dir: Path = Path("runs"), plan: DemoPlan = DemoPlan(), listen: tuple[str, ...] | None = None,
             view: bool = False) -> Path:  # fmt: skip
    """The paper part (two robots, PG-ELLA on the five paper tasks), then the unseen family task
    (demo_unseen.py); results in runs_dir/<timestamp>/ (module docstring)."""
    from rich.console import Console

    from sarl import demo_unseen

    console = Console()
    out = runs_dir / datetime.now().strftime("%Y%m%d-%H%M%S")
    (out / "curricula").mkdir(parents=True, exist_ok=True)
    curricula = demo_curricula(plan, plan.seed)
    learner = ["--algorithm", "pg-ella", "--checkpoint-dir", str(out / "checkpoint"), "--set", "pg-ella.base=reinforce"]
    extra = {"learner": learner, "environment": ["--reward", plan.reward]}
    t0 = time.monotonic()
    run = run_system(out, "paper tasks", curricula, extra, listen, console, view=view)
    metrics, status, interrupted = run.metrics, run.status, run.interrupted
    unseen = None
    if not interrupted and plan.unseen_episodes > 0:
        from sarl.expert_basis import EXPERT_BASIS

        unseen = demo_unseen.run(
            out, plan, listen, console, Path(plan.basis) if plan.basis else EXPERT_BASIS, view=view
        )
        metrics, interrupted = metrics + unseen.run.metrics, unseen.run.interrupted
    _write_results(out, metrics, status, time.monotonic() - t0, plan.reward, interrupted, console, unseen,
                   plan.basis or "expert basis")  # fmt: skip
    return out


def _write_results(out: Path, metrics, status, seconds: float, reward: str, interrupted: bool, console,
                   unseen=None, basis: str = "expert basis") -> None:  # fmt: skip
    """metrics.csv, learning_curve.png, summary.txt and summary.json, for a whole run or the part done."""
    from sarl import demo_unseen

    write_csv(out / "metrics.csv", metrics)
    plot_learning_curve(out / "learning_curve.png", metrics)
    figures = summary_figures(metrics)
    verdict = None
    if unseen is not None and unseen.mean_theta is not None and str(unseen.task) in figures:
        task = figures[str(unseen.task)]
        task["starts_from"] = basis
        e = unseen.mean_theta
        task["mean_theta"] = {"success": e["success_rate"], "return": e["mean_return"], "path_m": e["mean_distance"],
                              "starts": e["episodes"]}  # fmt: skip
        verdict = {"task": unseen.task, **demo_unseen.targets(task)}
    footer = (
        f"{'interrupted after ' if interrupted else ''}{len(metrics)} episodes "
        f"({sum(1 for m in metrics if m.evaluation)} of them evaluation) in {seconds:.0f} s; "
        f"learner consumed {status.trajectories_consumed} trajectories ({status.message}); PG-ELLA saw tasks "
        f"{list(status.tasks_seen)}"
    )
    text = summarize(figures, reward)
    (out / "summary.txt").write_text(text + "\n" + footer + "\n")
    summary = {
        "tasks": figures,
        "reward": reward,
        "interrupted": interrupted,
        "every_task_ends_at_90": not interrupted
        and bool(figures)
        and all(f["end"]["success"] >= 0.9 for f in figures.values()),
        "unseen_task": verdict,
        "seconds": seconds,
        "episodes": len(metrics),
        "trajectories_consumed": status.trajectories_consumed,
        "learner": status.message,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    say(console, text)
    if verdict:
        say(console,
            f"task {verdict['task']}, never seen: its zero-shot start is {verdict['start_minus_pi_u']:+.0%} against "
            f"θ_u and {verdict['start_minus_mean_theta']:+.0%} against the basis's mean θ on the same starts; it ends "
            f"at {verdict['end']:.0%}")  # fmt: skip
    say(console, footer)
    files = "metrics.csv, run.mcap, run.rrd, learning_curve.png, checkpoint/, summary.txt, summary.json"
    say(console, f"results: {out}/ ({files})")
