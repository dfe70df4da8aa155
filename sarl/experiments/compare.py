"""`sarl compare RUN_A RUN_B`: do two lifelong runs give the same statistics within their intervals?

Meant for a run in process beside the same study over the services (`--over-services`, docs/experiments.md,
"Over the services"): the two draw different episodes, so their figures agree only statistically. For
every method and figure (success rate: start, jumpstart, AUC, final; on the family: start, tune, update,
final, AUC, forward transfer) and every difference both runs report, it
puts the two intervals side by side and says whether they overlap. Returns are left out: over the services
they are under the training reward.
"""

from __future__ import annotations

import json
from pathlib import Path

from sarl.experiments import stats


class CompareError(ValueError):
    """Runs that cannot be compared: one line, exit 2."""


def _load(run: Path) -> dict:
    path = run / "results.json"
    try:
        figures = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise CompareError(f"{path}: no readable results ({exc})") from None
    if figures.get("experiment") != "lifelong":
        raise CompareError(f"{path} holds {figures.get('experiment')!r}, not a lifelong run")
    return figures


def _overlap(a: dict, b: dict) -> bool:
    return a["low"] <= b["high"] and b["low"] <= a["high"]


def _figures(entry: dict) -> dict[str, dict]:
    """A method's or difference's success intervals by figure: the friction study keeps them under
    `success_rate`, the family study (`--family`) at the top, beside its other intervals."""
    inner = entry.get("success_rate", entry)
    return {k: v for k, v in inner.items() if isinstance(v, dict) and "low" in v}


def agreement(a: dict, b: dict) -> list[dict]:
    """One row per (what, figure) both runs report: their success intervals and whether they overlap."""
    if a["tasks"] != b["tasks"] or a["profile"]["seeds"] != b["profile"]["seeds"]:
        raise CompareError("the runs differ in tasks or seeds; compare runs of the same study")
    rows = []
    sections = (("summary", a["summary"], b["summary"]), ("comparisons", a["comparisons"], b["comparisons"]))
    for _, left, right in sections:
        for what in left:
            if what not in right:
                continue
            for figure, x in _figures(left[what]).items():  # start, jumpstart, auc, final, ...
                y = _figures(right[what]).get(figure)
                if y is None:
                    continue
                rows.append({"what": what, "figure": figure, "a": x, "b": y, "overlap": _overlap(x, y)})
    return rows


def compare(run_a: Path, run_b: Path) -> str:
    """The agreement of two runs as a markdown table, with a count of the intervals that overlap."""
    rows = agreement(_load(run_a), _load(run_b))
    lines = [
        f"# {run_a} (A) against {run_b} (B): success, 95% intervals",
        "",
        "| method or difference | figure | A | B | overlap |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        a, b = stats.fmt(r["a"], 100), stats.fmt(r["b"], 100)
        lines.append(f"| {r['what']} | {r['figure']} | {a} | {b} | {'yes' if r['overlap'] else '**no**'} |")
    agree = sum(r["overlap"] for r in rows)
    lines += ["", f"{agree} of {len(rows)} interval pairs overlap."]
    return "\n".join(lines) + "\n"
