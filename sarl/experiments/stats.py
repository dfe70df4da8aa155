"""Means with 95% confidence intervals, and paired differences (docs/experiments.md, "Statistics").

Intervals are Student-t intervals of the mean: over seeds for a figure averaged per seed, over the pairs
for a paired difference. With one value there is no interval (half-width NaN).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

#: Two-sided 95% Student-t quantiles t_{0.975, df}, df = 1..30; larger df use the normal 1.96.
T_975 = (
    12.706,
    4.303,
    3.182,
    2.776,
    2.571,
    2.447,
    2.365,
    2.306,
    2.262,
    2.228,
    2.201,
    2.179,
    2.160,
    2.145,
    2.131,
    2.120,
    2.110,
    2.101,
    2.093,
    2.086,
    2.080,
    2.074,
    2.069,
    2.064,
    2.060,
    2.056,
    2.052,
    2.048,
    2.045,
    2.042,
)


def t_quantile(df: int) -> float:
    if df < 1:
        return math.nan
    return T_975[df - 1] if df <= len(T_975) else 1.96


def interval(values: Sequence[float]) -> dict:
    """{mean, half, low, high, n}: the mean of `values` and its 95% t-interval."""
    x = np.asarray(values, dtype=np.float64)
    n = len(x)
    if n == 0:
        return {"mean": math.nan, "half": math.nan, "low": math.nan, "high": math.nan, "n": 0}
    mean = float(x.mean())
    half = float(t_quantile(n - 1) * x.std(ddof=1) / math.sqrt(n)) if n > 1 else math.nan
    return {"mean": mean, "half": half, "low": mean - half, "high": mean + half, "n": n}


def paired(a: Sequence[float], b: Sequence[float]) -> dict:
    """The interval of a - b over pairs (a_i, b_i), with `excludes_zero` when it lies on one side of 0."""
    if len(a) != len(b):
        raise ValueError(f"paired figures need as many a as b, got {len(a)} and {len(b)}")
    out = interval(np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64))
    out["excludes_zero"] = bool(out["n"] > 1 and (out["low"] > 0 or out["high"] < 0))
    return out


def fmt(i: dict, scale: float = 1.0, digits: int = 1) -> str:
    """'m ± h' of an interval, scaled (100 for percentages)."""
    if math.isnan(i["half"]):
        return f"{i['mean'] * scale:.{digits}f}"
    return f"{i['mean'] * scale:.{digits}f} ± {i['half'] * scale:.{digits}f}"


def fmt_marked(i: dict, scale: float = 1.0) -> str:
    """`fmt` of a paired difference, with " *" when its interval excludes zero."""
    return fmt(i, scale) + (" *" if i.get("excludes_zero") else "")


def moving_average(x: Sequence[float], window: int) -> np.ndarray:
    """Trailing mean over up to `window` values (the first values average what there is)."""
    x = np.asarray(x, dtype=np.float64)
    c = np.concatenate(([0.0], np.cumsum(x)))
    idx = np.arange(1, len(x) + 1)
    lo = np.maximum(0, idx - window)
    return (c[idx] - c[lo]) / (idx - lo)


def task_means(chains: dict[int, dict[int, dict[str, float]]]) -> dict[str, dict[str, float]]:
    """Per task index (as a string, for JSON), each figure's mean over the seeds whose chain met the task;
    `chains` is seed -> task -> figure -> value (both lifelong studies' per-task figures)."""
    tasks = sorted({t for c in chains.values() for t in c})
    figures = {f: None for c in chains.values() for fs in c.values() for f in fs}
    return {str(t): {f: float(np.mean([c[t][f] for c in chains.values() if t in c])) for f in figures} for t in tasks}
