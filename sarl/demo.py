"""`sarl demo` / `make demo`: the real system on a short lifelong PG-ELLA run over the five paper tasks.

The supervisor starts the router and every service; the agent runs the curriculum below; this process
watches every robot's episode metrics with a progress bar. Results go to `runs/<timestamp>/`: `metrics.csv`
(one row per episode), `checkpoint/` (the learner's state, by a `checkpoint` query), `curriculum.json`,
`learning_curve.png` and `summary.txt`.

Curriculum (PG-ELLA): tasks 1 and 2 start from the user policy π_u (10 episodes each, the paper's
schedule); tasks 3, 4, 5 are new to the learner and start from its shared basis (no π_u); then a second
round over all five tasks under the learned policies.
"""

from __future__ import annotations

import csv
import io
import threading
import time
from datetime import datetime
from pathlib import Path

import numpy as np

from deploy.supervisor import Supervisor, SupervisorError
from schemas import keys
from schemas.messages import EpisodeMetrics, LearnerCommand, LearnerStatus
from services.agent.curriculum import Curriculum, Stage
from services.runtime import ServiceRuntime
from services.session import SessionConfig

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
)


def demo_curriculum(episodes: int = 40, second_round: int = 20, seed: int = 0) -> Curriculum:
    return Curriculum(
        seed=seed,
        default_algorithm="pg-ella",
        stages=(
            Stage(tasks=(1, 2), episodes_per_task=episodes, policy="mix", user_episodes=10),
            Stage(tasks=(3, 4, 5), episodes_per_task=episodes, policy="learned"),
            Stage(tasks=(1, 2, 3, 4, 5), episodes_per_task=second_round, policy="learned"),
        ),
    )


def write_csv(path: Path, metrics: list[EpisodeMetrics]) -> None:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(FIELDS)
        for m in sorted(metrics, key=lambda m: m.episode):
            w.writerow([getattr(m, k) for k in FIELDS])


def plot_learning_curve(path: Path, metrics: list[EpisodeMetrics], window: int = 10) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ms = sorted(metrics, key=lambda m: m.episode)
    ep = np.array([m.episode for m in ms])
    ret = np.array([m.total_reward for m in ms])
    succ = np.array([m.success for m in ms], dtype=float)
    task = np.array([m.task_index for m in ms])
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(10, 6.5), sharex=True)
    colours = plt.cm.tab10(np.arange(10))
    for t in sorted(set(task)):
        sel = task == t
        a1.scatter(ep[sel], ret[sel], s=9, color=colours[t % 10], label=f"task {t}")
    kernel = np.ones(window) / window
    if len(ret) >= window:
        a1.plot(ep[window - 1 :], np.convolve(ret, kernel, "valid"), color="black", lw=1.5, label=f"mean of {window}")
        a2.plot(ep[window - 1 :], np.convolve(succ, kernel, "valid"), color="black", lw=1.5)
    user = np.array([m.policy_source == "user" for m in ms])
    a2.fill_between(ep, 0, 1, where=user, color="0.85", step="mid", label="following π_u")
    a1.set_ylabel("return (paper PG reward)")
    a2.set_ylabel(f"success rate ({window} episodes)")
    a2.set_xlabel("episode")
    a2.set_ylim(-0.02, 1.02)
    a1.legend(ncol=6, fontsize=8, loc="lower right")
    a2.legend(fontsize=8, loc="lower right")
    a1.set_title("sarl: lifelong PG-ELLA over the paper's five friction tasks")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def summarize(metrics: list[EpisodeMetrics], curriculum: Curriculum) -> str:
    ms = sorted(metrics, key=lambda m: m.episode)
    lines = ["task  stage            episodes  success  mean return  first 10: success / return"]
    start = 0
    for i, stage in enumerate(curriculum.stages):
        for t in stage.tasks:
            chunk = ms[start : start + stage.episodes_per_task]
            start += stage.episodes_per_task
            if not chunk:
                continue
            head = chunk[:10]
            lines.append(
                f"{t:>4}  {i + 1} ({stage.policy:<7}, π_u {stage.user_episodes:>2})  {len(chunk):>8}  "
                f"{np.mean([m.success for m in chunk]):7.0%}  {np.mean([m.total_reward for m in chunk]):11.1f}"
                f"  {np.mean([m.success for m in head]):6.0%} / {np.mean([m.total_reward for m in head]):.1f}"
            )
    return "\n".join(lines)


class MetricsWatcher:
    """Collects EpisodeMetrics from every robot; `changed` is set on each arrival."""

    def __init__(self, rt: ServiceRuntime):
        self.rt = rt
        self.items: list[EpisodeMetrics] = []
        self.changed = threading.Event()
        self.sub = rt.subscribe(keys.AGENT_METRICS_ALL, self._on)

    def _on(self, sample) -> None:
        metrics = self.rt.decode_or_drop(EpisodeMetrics, sample.payload.to_bytes(), "agent/metrics")
        if metrics is not None:
            self.items.append(metrics)
            self.changed.set()

    def info(self, window: int = 20) -> str:
        recent = self.items[-window:]
        if not recent:
            return ""
        return (
            f"task {recent[-1].task_index}  success({window}) {np.mean([m.success for m in recent]):.0%}  "
            f"return({window}) {np.mean([m.total_reward for m in recent]):.1f}"
        )


def _follow(runner: threading.Thread, watcher: MetricsWatcher, total: int, console) -> None:
    """A progress bar over the episodes until the supervisor's run ends."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("{task.fields[info]}"),
    )
    with Progress(*columns, console=console) as progress:
        bar = progress.add_task("episodes", total=total, info="")
        while runner.is_alive():
            watcher.changed.wait(0.5)
            watcher.changed.clear()
            progress.update(bar, completed=len(watcher.items), info=watcher.info())
        progress.update(bar, completed=len(watcher.items))


def run_demo(
    runs_dir: Path = Path("runs"), episodes: int = 40, second_round: int = 20, listen: tuple[str, ...] | None = None
) -> Path:
    from rich.console import Console

    console = Console()
    out = runs_dir / datetime.now().strftime("%Y%m%d-%H%M%S")
    out.mkdir(parents=True, exist_ok=True)
    curriculum = demo_curriculum(episodes, second_round)
    (out / "curriculum.json").write_text(curriculum.model_dump_json(indent=2))
    log = io.StringIO()
    sup = Supervisor(
        listen=listen,
        out=log,
        extra_args={
            "agent": ["--curriculum", str(out / "curriculum.json")],
            "learner": ["--algorithm", "pg-ella", "--checkpoint-dir", str(out / "checkpoint")],
        },
    )
    t0 = time.monotonic()
    try:
        cold = sup.start()
        console.print(f"[bold]sarl demo[/]: router and 4 services up in {cold:.2f} s; results in {out}")
        operator = SessionConfig(connect=(sup.connect_endpoint(),))
        with ServiceRuntime("operator", "0", operator, handle_signals=False) as rt:
            watcher = MetricsWatcher(rt)
            runner = threading.Thread(target=sup.run, kwargs={"until": lambda: sup.finished("agent")}, daemon=True)
            runner.start()
            _follow(runner, watcher, curriculum.total_episodes, console)
            if sup.failure:
                raise SupervisorError(sup.failure)
            command = LearnerCommand(command="checkpoint", path=str(out / "checkpoint"))
            status = rt.query(keys.LEARNER_CONTROL, command, LearnerStatus, 30.0)
    finally:
        sup.stop()
        (out / "supervisor.log").write_text(log.getvalue())
    metrics = watcher.items
    write_csv(out / "metrics.csv", metrics)
    plot_learning_curve(out / "learning_curve.png", metrics)
    summary = summarize(metrics, curriculum)
    footer = (
        f"{len(metrics)} episodes in {time.monotonic() - t0:.0f} s; learner consumed "
        f"{status.trajectories_consumed} trajectories ({status.message}); PG-ELLA saw tasks "
        f"{list(status.tasks_seen)}"
    )
    (out / "summary.txt").write_text(summary + "\n" + footer + "\n")
    console.print(summary)
    console.print(footer)
    console.print(f"results: {out}/ (metrics.csv, learning_curve.png, checkpoint/, summary.txt)")
    return out
