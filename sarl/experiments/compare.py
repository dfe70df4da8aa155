"""`sarl compare RUN_A RUN_B`: do two lifelong runs give the same statistics within their intervals?

Meant for a run in process beside the same study over the services (`--over-services`, docs/experiments.md,
"Over the services"): the two draw different episodes, so their figures agree only statistically. For
every method and figure (success rate: start, jumpstart, AUC, final; on the family: start, tune, update,
final, AUC, forward transfer; trained to criterion, the share solved and the trajectories to criterion) and
every difference both runs report, it
puts the two intervals side by side and says whether they overlap. Returns are left out: over the services
they are under the training reward.

A family run whose orders are the beginnings of the other's (`--tasks 5` beside the full study) is compared
with the longer run's figures over those first tasks, recomputed from its chains (`jobs/`): a chain's first
tasks do not depend on the ones after them. Final is then left out (the longer run's comes after all its
tasks), and Update beside a run over the services (there it is Tune's figure).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from sarl.experiments import stats
from schemas.errors import SarlError


class CompareError(SarlError, ValueError):
    """Runs that cannot be compared: one line, exit 2."""


def _load(run: Path) -> dict:
    path = run / "results.json"
    try:
        figures = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise CompareError(f"{path}: no readable results ({exc})") from None
    if figures.get("experiment") not in ("lifelong", "lifelong-family"):
        raise CompareError(f"{path} holds {figures.get('experiment')!r}, not a run of a lifelong study")
    return figures


def _overlap(a: dict, b: dict) -> bool:
    return a["low"] <= b["high"] and b["low"] <= a["high"]


def _figures(entry: dict) -> dict[str, dict]:
    """A method's or difference's success intervals by figure: the friction study keeps them under
    `success_rate`, the family study (lifelong-family) at the top, beside its other intervals."""
    inner = entry.get("success_rate", entry)
    return {k: v for k, v in inner.items() if isinstance(v, dict) and "low" in v}


#: What a run trained to criterion adds (lifelong_criterion.summary): the share solved, and the median
#: trajectories to criterion (a count, not a rate). Check episodes follow from these.
CRITERION = ("solved", "trajectories")


def agreement(a: dict, b: dict, left_out: frozenset[str] = frozenset()) -> list[dict]:
    """One row per (what, figure) both runs report, but the figures `left_out`: their success intervals
    and whether they overlap."""
    if a["tasks"] != b["tasks"] or a["profile"]["seeds"] != b["profile"]["seeds"]:
        raise CompareError("the runs differ in tasks or seeds; compare runs of the same study")
    rows = []
    sections = (("summary", a["summary"], b["summary"]), ("comparisons", a["comparisons"], b["comparisons"]),
                ("criterion", a.get("criterion", {}), b.get("criterion", {})))  # fmt: skip
    for section, left, right in sections:
        for what in left:
            if what not in right:
                continue
            for figure, x in _figures(left[what]).items():  # start, jumpstart, auc, final, ...
                y = _figures(right[what]).get(figure)
                if y is None or figure in left_out or (section == "criterion" and figure not in CRITERION):
                    continue
                rows.append({"what": what, "figure": figure, "a": x, "b": y, "overlap": _overlap(x, y)})
    return rows


def first_tasks(run: Path, figures: dict, n: int) -> dict:
    """A family run's figures over the first `n` tasks of each of its orders, recomputed from its chains."""
    from sarl.experiments import lifelong_family
    from sarl.experiments.runner import Profile

    def cut(chain: dict) -> dict:
        if chain["job"]["method"] == "oracle":  # evaluated, not trained: one chain over every task, all seeds'
            return chain
        tasks = [r for r in chain["tasks"] if r["position"] < n]
        kept = {r["task"] for r in tasks}
        return {**chain, "tasks": tasks, "final": [r for r in chain["final"] if r["task"] in kept]}

    chains = [json.loads(p.read_text()) for p in sorted((run / "jobs").glob("[0-9][0-9][0-9][0-9].json"))]
    if not chains:
        raise CompareError(f"{run}/jobs holds no chains to recompute its first {n} tasks from")
    known = {f.name for f in dataclasses.fields(Profile)} - {"tasks", "over_services"}
    profile = Profile(**{k: v for k, v in figures["profile"].items() if k in known}, tasks=n)  # (criterion too)
    return {**figures, **lifelong_family.analyze([cut(c) for c in chains], profile)}


def aligned(run_a: Path, run_b: Path) -> tuple[dict, dict, frozenset[str], list[str]]:
    """Both runs' figures made comparable: (a, b, figures left out, notes saying why)."""
    a, b = _load(run_a), _load(run_b)
    if a["experiment"] != b["experiment"]:
        raise CompareError(f"{run_a} is a {a['experiment']} run and {run_b} a {b['experiment']} one: compare runs "
                           "of the same study")  # fmt: skip
    left_out, notes = set(), []
    orders_a, orders_b = a.get("orders"), b.get("orders")
    if orders_a and orders_b and len(orders_a[0]) != len(orders_b[0]):
        (long, run), short = ((a, run_a), b) if len(orders_a[0]) > len(orders_b[0]) else ((b, run_b), a)
        n = len(short["orders"][0])
        if [o[:n] for o in long["orders"]] != short["orders"]:
            raise CompareError(f"{run}'s orders do not begin with the other run's: compare runs of the same study")
        cut = first_tasks(run, long, n)
        a, b = (cut, b) if long is a else (a, cut)
        left_out.add("final")
        notes.append(f"{run}: its figures over the first {n} tasks of each order, recomputed from its chains; "
                     "Final left out (there it comes after all its tasks).")  # fmt: skip
    if a["profile"].get("over_services") != b["profile"].get("over_services") and "orders" in a:
        left_out.add("update")
        notes.append("Update left out: over the services it is Tune's figure (not measured between tasks).")
    return a, b, frozenset(left_out), notes


def compare(run_a: Path, run_b: Path) -> str:
    """The agreement of two runs as a markdown table, with a count of the intervals that overlap."""
    a, b, left_out, notes = aligned(run_a, run_b)
    rows = agreement(a, b, left_out)
    lines = [f"# {run_a} (A) against {run_b} (B): success (%), trajectories to criterion, 95% intervals", "", *notes,
             *([""] if notes else [])]  # fmt: skip
    lines += ["| method or difference | figure | A | B | overlap |", "|---|---|---|---|---|"]
    for r in rows:
        scale = 1 if r["figure"] == "trajectories" else 100
        a, b = stats.fmt(r["a"], scale), stats.fmt(r["b"], scale)
        lines.append(f"| {r['what']} | {r['figure']} | {a} | {b} | {'yes' if r['overlap'] else '**no**'} |")
    agree = sum(r["overlap"] for r in rows)
    lines += ["", f"{agree} of {len(rows)} interval pairs overlap."]
    return "\n".join(lines) + "\n"
