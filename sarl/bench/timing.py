"""Small helpers shared by the benchmarks."""

from __future__ import annotations

import statistics
from collections.abc import Callable


def rate(count: int, seconds: float) -> float:
    """Events per second; 0 for a zero duration."""
    return count / seconds if seconds > 0 else 0.0


def interleaved(rounds: int, runs: dict[str, Callable[[], float]]) -> dict[str, list[float]]:
    """Run each measurement once per round, alternating, so machine noise hits all of them alike."""
    out: dict[str, list[float]] = {name: [] for name in runs}
    for _ in range(rounds):
        for name, fn in runs.items():
            out[name].append(fn())
    return out


def median(values: list[float]) -> float:
    return statistics.median(values) if values else float("nan")
