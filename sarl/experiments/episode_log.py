"""What an experiment writes as it goes: one CSV row per episode, appended and flushed at once, so an
interrupted run keeps every episode it finished (docs/experiments.md, "Output")."""

from __future__ import annotations

import csv
import os
from dataclasses import asdict
from pathlib import Path

#: Columns of every experiment's episodes.csv.
EPISODE_COLUMNS = (
    "run",
    "method",
    "seed",
    "position",
    "task",
    "kind",
    "trajectories",
    "episodes",
    "success",
    "return",
    "steps",
)


class EpisodeLog:
    """Appends rows to `path` (a per-job CSV; `merge` joins them). kind: ``train`` (one episode) or
    ``eval`` (a deterministic evaluation: `episodes` held-out starts, success as a rate, means)."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = self.path.open("w", newline="")
        self._writer = csv.writer(self._file)
        self._writer.writerow(EPISODE_COLUMNS)
        self._file.flush()

    def training(self, run: str, method: str, seed: int, task: int, n: int, trajectory, position: int = 0) -> None:
        """One training episode (a Trajectory, or the EpisodeMetrics an agent published), the `n`-th on
        its task."""
        if hasattr(trajectory, "rewards"):
            outcome = (float(trajectory.success), float(trajectory.rewards.sum()), float(trajectory.horizon))
        else:
            outcome = (float(trajectory.success), float(trajectory.total_reward), float(trajectory.steps))
        self._row(run, method, seed, position, task, "train", n, 1, *outcome)

    def evaluation(self, run: str, method: str, seed: int, task: int, n: int, e, position: int = 0) -> None:
        """One deterministic evaluation after `n` trajectories on the task (an `Evaluation` or its dict)."""
        e = e if isinstance(e, dict) else asdict(e)
        self._row(
            run,
            method,
            seed,
            position,
            task,
            "eval",
            n,
            e["episodes"],
            e["success_rate"],
            e["mean_return"],
            e["mean_steps"],
        )

    def _row(self, *values) -> None:
        *head, success, ret, steps = values
        self._writer.writerow((*head, f"{success:.4g}", f"{ret:.6g}", f"{steps:.6g}"))
        self._file.flush()

    def close(self) -> None:
        self._file.close()


def merge(parts: list[Path], out: Path) -> int:
    """Concatenate per-job CSVs (same header) into `out`; returns the number of data rows."""
    rows = 0
    with out.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(EPISODE_COLUMNS)
        for part in parts:
            if not part.exists():
                continue
            with part.open(newline="") as g:
                reader = csv.reader(g)
                next(reader, None)
                for row in reader:
                    writer.writerow(row)
                    rows += 1
    return rows
