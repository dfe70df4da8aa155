"""The report and plots of `sarl experiment lifelong --family` (lifelong_family.py's figures)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sarl.experiments import stats
from sarl.experiments.lifelong_criterion import BY_KIND_FIGURES
from sarl.experiments.lifelong_family import FIGURES, MAIN, by_label, settings, settings_text
from sarl.experiments.runner import Profile

HEAD = {"start": "Start", "tune": "Tune", "update": "Update", "final": "Final", "auc": "AUC"}


def _header(first: str, *extra: str) -> list[str]:
    """A table's head row and rule: `first`, one column per figure, then `extra`."""
    columns = [first, *(HEAD[x] for x in FIGURES), *extra]
    return ["| " + " | ".join(columns) + " |", "|---" * len(columns) + "|"]


def _marked(i: dict) -> str:
    return stats.fmt_marked(i, 100)


def report(f: dict) -> str:
    lines = [
        "# Lifelong on the rescue family: LPG-FTW and PG-ELLA against every simple start",
        "",
        *_reduced(f),
        settings_text(f),
        "",
        "## Success rate (%)",
        "",
        *_header("method", "forward transfer", "Start from task max(k, 2) + 1"),
    ]
    for label, m in f["summary"].items():
        later = stats.fmt(m["start_after_first"], 100) if m.get("start_after_first") else "—"
        ft = m["forward_transfer"]
        lines.append(f"| {label} | " + " | ".join(stats.fmt(m[x], 100) for x in FIGURES)
                     + f" | {stats.fmt(ft, 100)} ({ft['undefined']} undefined) | {later} |")  # fmt: skip
    lines += [
        "",
        "Forward transfer: (AUC − AUC_scratch) / (1 − AUC_scratch) per task, in %, over the tasks where scratch's "
        "AUC < 1 (the others are counted as undefined). The last column leaves out the first max(k, 2) tasks of "
        "each order, before which no zero-shot start exists (LPG-FTW needs its k columns and two coded tasks).",
        "",
        "## Differences (success points, paired by seed)",
        "",
        *_header("comparison"),
    ]
    for label, c in f["comparisons"].items():
        lines.append(f"| {label} | " + " | ".join(_marked(c[x]) for x in FIGURES) + " |")
    lines += ["", "`*`: the interval excludes zero.", ""]
    if f["ablations"]:
        s = f["settings"]
        lines += [
            f"## Ablations (first {s['ablation_tasks']} tasks, {s['ablation_seeds']} seeds; variant minus its "
            "method with the defaults)",
            "",
            *_header("variant"),
        ]
        for label, a in f["ablations"].items():
            lines.append(f"| {label} | " + " | ".join(_marked(a[x]) for x in FIGURES) + " |")
        lines.append("")
    if f.get("criterion"):
        lines += criterion_section(f)
    lines += targets_table(f)
    real = f.get("real_time")
    took = f"Took {f['seconds_this_run']:.0f} s this run."
    if real:  # a study resumed over several sessions: the sum of their wall times
        took += (f" Real time {real['seconds']:.0f} s ({real['seconds'] / 3600:.2f} h) over {len(real['sessions'])} "
                 f"session(s) with {', '.join(str(x['workers']) for x in real['sessions'])} workers; the chains' own "
                 f"time {real['job_seconds']:.0f} s.")  # fmt: skip
    lines += ["", f"Plots: {', '.join(f['plots'])}.", took]
    return "\n".join(lines) + "\n"


def targets_table(f: dict) -> list[str]:
    """The targets: each one's measured value, threshold and verdict."""
    lines = ["## Targets", "", "| target | measured | threshold | holds |", "|---|---|---|---|"]
    for name, t in f["targets"].items():
        lines.append(f"| {name} | {t['value']:.3f} | {t['op']} {t['threshold']} | {'yes' if t['holds'] else 'NO'} |")
    return lines


def _reduced(f: dict) -> list[str]:
    """A warning line for a run on fewer orders or tasks than the study's (for iterating, never published)."""
    p, full = f.get("profile", {}), settings(Profile(5, quick=False))["tasks"]
    if p.get("quick") or (p.get("seeds", 5) >= 5 and len(f["tasks"]) >= full):
        return []
    return [
        f"**Reduced**: {p.get('seeds')} seeds and {len(f['tasks'])} tasks where the study has 5 and {full}; "
        "for iterating, never the published figure.",
        "",
    ]


def criterion_section(f: dict) -> list[str]:
    """Share solved, trajectories to criterion and check episodes per method, then share solved by kind."""
    s = f["settings"]
    kinds = sorted({k for c in f["criterion"].values() for k in c["by_kind"]})
    lines = [
        f"## Trained to criterion ({s['criterion']:.0%} of {s['n_check']} check starts, checked every "
        f"{s['check_every']} trajectories, cap {s['budget']})",
        "",
        "| method | solved (%) | trajectories to criterion (median per order, censored at the cap) | check "
        "episodes per order | " + " | ".join(f"solved, {k} (%)" for k in kinds) + " |",
        "|---" * (4 + len(kinds)) + "|",
    ]
    for label, c in f["criterion"].items():
        by_kind = [stats.fmt(c["by_kind"][k]["solved"], 100) if k in c["by_kind"] else "—" for k in kinds]
        lines.append(f"| {label} | {stats.fmt(c['solved'], 100)} | {stats.fmt(c['trajectories'])} | "
                     f"{stats.fmt(c['check_episodes'], 1, 0)} | " + " | ".join(by_kind) + " |")  # fmt: skip
    lines += ["", "Check episodes run on starts of their own and are not training trajectories; Tune is evaluated "
              "on the report's starts at the count a task stopped at. Agreement across orders (the cosine of two "
              "orders' changes from θ_u on a task both solved):", ""]  # fmt: skip
    for label, c in f["criterion"].items():
        a = c.get("agreement", {})
        told = f"{stats.fmt(a, 1, 2)} over {a['pairs']} pairs" if a.get("pairs") else "no task solved in two orders"
        lines.append(f"- {label}: {told}")
    return [*lines, "", *_shortfalls(f), *_by_kind_tables(f, kinds)]


def _shortfalls(f: dict) -> list[str]:
    """Why a start or a Final falls short: each method's share of tasks 11-30 that start below θ_u's, and how
    well each lifelong learner's final L holds the solutions it folded."""
    lines = [
        "Starts below θ_u's (the share of tasks 11-30, all of a shorter order, whose Start is below "
        "scratch's, which is θ_u's):",
        "",
    ]
    lines += [f"- {label}: {stats.fmt(c['below_user'], 100)}%" for label, c in f["criterion"].items()
              if c.get("below_user")]  # fmt: skip
    if f.get("late_start"):  # the tasks the Start targets are measured on, for every chain
        lines += [
            "",
            "Start on tasks 11-30 (all of a shorter order), every chain with the oracle and the fed arms:",
            "",
        ]
        lines += [f"- {label}: {stats.fmt(i, 100)}%" for label, i in f["late_start"].items()]
    fits = {label: c["basis_fit"] for label, c in f["criterion"].items() if c.get("basis_fit")}
    if fits:
        lines += ["", "The final basis and the solutions it folded (the solved tasks it trained): the share of "
                  "their centred variance span(L) holds, and the median distance from a θ_t to span(L) beside "
                  "the median |θ_t|:", ""]  # fmt: skip
        lines += [f"- {label}: {stats.fmt(b['variance_in_span'], 100)}% of the variance; distance "
                  f"{stats.fmt(b['distance'], 1, 2)} against |θ_t| {stats.fmt(b['norm'], 1, 2)}"
                  for label, b in fits.items()]  # fmt: skip
    return [*lines, ""]


def _by_kind_tables(f: dict, kinds: list[str]) -> list[str]:
    """One table per kind of task (sign of the bearing offset, worn side): every criterion figure of each
    method over that kind's tasks of each order, with intervals over orders."""
    head = ["solved", "trajectories to criterion", *(HEAD[x] for x in BY_KIND_FIGURES)]
    lines = ["## By kind", ""]
    for kind in kinds:
        rows = {label: c["by_kind"][kind] for label, c in f["criterion"].items() if kind in c["by_kind"]}
        tasks = next(iter(rows.values()))["tasks"]
        lines += [f"### {kind} ({tasks} tasks of each order)", "", "| method | " + " | ".join(head) + " |",
                  "|---" * (1 + len(head)) + "|"]  # fmt: skip
        for label, k in rows.items():
            cells = [stats.fmt(k["solved"], 100), stats.fmt(k["trajectories"]),
                     *(stats.fmt(k[x], 100) for x in BY_KIND_FIGURES)]  # fmt: skip
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
        lines.append("")
    return lines


def plots(f: dict, results: list[dict], out: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    chains, base = by_label(results), f["settings"]["bases"][0]
    fig, axes = plt.subplots(1, 2, figsize=(12, 4), sharey=True)
    for ax, figure in zip(axes, ("start", "auc"), strict=True):
        for method in MAIN:
            c = chains.get(f"{method}/{base}")
            if not c:
                continue
            curve = np.mean([[c[s][t][figure] for t in f["orders"][s]] for s in sorted(c)], axis=0)
            ax.plot(np.arange(1, len(curve) + 1), stats.moving_average(curve, 5) * 100, label=method)
        ax.set_title(f"{HEAD[figure]} success by task position ({base})")
        ax.set_xlabel("task position in the sequence")
    axes[0].set_ylabel("success, % (moving mean of 5)")
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "start_and_auc_by_position.png", dpi=100)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(10, 4))
    labels = [k for k in f["comparisons"] if k.startswith(f"lpg-ftw/{base} - ")]
    for offset, figure in enumerate(("start", "auc", "final")):
        vals = [f["comparisons"][k][figure] for k in labels]
        x = np.arange(len(labels)) + (offset - 1) * 0.25
        ax.bar(x, [v["mean"] * 100 for v in vals], 0.25, yerr=[np.nan_to_num(v["half"]) * 100 for v in vals],
               label=HEAD[figure], capsize=3)  # fmt: skip
    ax.axhline(0, color="black", lw=0.8)
    ax.set_xticks(np.arange(len(labels)), [k.split(" - ")[1] for k in labels], fontsize=7)
    ax.set_ylabel("LPG-FTW minus method, success pts (95% CI)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "lpg_ftw_differences.png", dpi=100)
    plt.close(fig)
    return ["start_and_auc_by_position.png", "lpg_ftw_differences.png"]
