"""`sarl experiment lifelong-family --out DIR --interim`: the figures of a study's finished chains
while it is still running or cut off between sessions (docs/lifelong.md, "The study on the family").

Per method and chain variant: the mean over each finished chain's tasks of Start, Tune, Update, Final and
AUC (success rates, as in the study's report), and the seeds (task orders) behind it; trained to criterion,
the share of tasks solved and the median trajectories to criterion over every finished task (a task not
solved counted at the cap). With one or two seeds these are figures of those orders, not intervals over
orders: the table says how many. A study trained to criterion gets its report's criterion sections too
(share solved by kind, the shortfalls, a table per kind) and its targets, each over the orders the methods
it compares have finished: interim verdicts, never the published ones.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from sarl.experiments.lifelong_family import FIGURES, task_figures
from sarl.experiments.runner import ExperimentError


def finished_chains(out: Path) -> list[dict]:
    """The results of the finished jobs in the run directory `out` (jobs/NNNN.json)."""
    if not (out / "experiment.json").exists():
        raise ExperimentError(f"{out} holds no experiment (no experiment.json)")
    return [json.loads(p.read_text()) for p in sorted((out / "jobs").glob("[0-9][0-9][0-9][0-9].json"))]


def interim_figures(results: list[dict]) -> dict[str, dict]:
    """label ("method/base[ variant]") -> {seeds, tasks, and per figure the mean over seeds of the per-seed
    task means}."""
    chains: dict[str, dict[int, dict]] = {}
    for r in results:
        j = r["job"]
        label = "oracle" if j["method"] == "oracle" else f"{j['method']}/{j['base']}{j['variant']}"
        chains.setdefault(label, {})[j["seed"]] = task_figures(r)
    out = {}
    for label, by_seed in chains.items():
        per_seed = {f: [float(np.mean([t[f] for t in tasks.values()])) for tasks in by_seed.values()] for f in FIGURES}
        out[label] = {"seeds": sorted(by_seed), "tasks": len(next(iter(by_seed.values()))),
                      **{f: float(np.mean(v)) for f, v in per_seed.items()}}  # fmt: skip
        rows = [t for tasks in by_seed.values() for t in tasks.values() if "solved" in t]
        if rows:  # trained to criterion: the share solved and the trajectories taken (a task not solved ran to the cap)
            out[label]["solved"] = float(np.mean([t["solved"] for t in rows]))
            out[label]["trajectories"] = float(np.median([t["trajectories"] for t in rows]))
    return out


def interim_table(out: Path) -> str:
    """A markdown table of `interim_figures` for the run in `out`, with the jobs finished of all."""
    results = finished_chains(out)
    total = len(json.loads((out / "sessions.json").read_text())) if (out / "sessions.json").exists() else 0
    rows = [
        "| chains | seeds | tasks | Start | Tune | Update | Final | AUC | solved | trajectories to criterion |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for label, f in interim_figures(results).items():
        cells = " | ".join(f"{100 * f[x]:.1f}%" for x in FIGURES)
        criterion = f"{100 * f['solved']:.1f}% | {f['trajectories']:.0f}" if "solved" in f else "— | —"
        rows.append(f"| {label} | {','.join(map(str, f['seeds']))} | {f['tasks']} | {cells} | {criterion} |")
    head = (f"{out}: {len(results)} jobs finished ({total} session(s) ended); each figure the mean over a chain's "
            "tasks, then over the seeds listed (no interval: an interim table)")  # fmt: skip
    return "\n".join([head, "", *rows, *_criterion_sections(out, results)])


def _criterion_sections(out: Path, results: list[dict]) -> list[str]:
    """For a criterion study with its oracle and scratch chains finished: the report's criterion sections and
    targets over the finished chains, headed as interim; nothing otherwise."""
    from sarl.experiments.lifelong_family import analyze
    from sarl.experiments.lifelong_family_report import criterion_section, targets_table
    from sarl.experiments.runner import Profile

    meta = json.loads((out / "experiment.json").read_text())
    methods = {r["job"]["method"] for r in results}
    if meta.get("criterion") is None or not {"oracle", "scratch"} <= methods:
        return []
    profile = Profile(meta["seeds"], meta["quick"], meta.get("over_services", False), meta.get("tasks"),
                      meta["criterion"], meta["check_every"], meta["cap"])  # fmt: skip
    f = analyze(results, profile)
    note = ("**Interim**: over the chains finished so far; an interval over fewer than five orders is wide or "
            "missing, and each target pairs only the orders its methods have all finished.")  # fmt: skip
    return ["", note, "", *criterion_section(f), *targets_table(f)]
