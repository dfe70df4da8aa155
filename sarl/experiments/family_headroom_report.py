"""The report and plots of `sarl experiment family` (family.py computes every figure they show)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sarl.experiments import stats

LABELS = {
    "theta_star": "θ*_t (its own, tuned)",
    "pi_u": "θ_u",
    "mean_theta_star": "mean of the θ*",
    "best_single": "single best θ for the family",
    "previous_theta_star": "previous task's θ* (sampled orders)",
    "regression": "descriptor → θ* regression (leave one out)",
}


def _pct(i: dict) -> str:
    return stats.fmt(i, 100)


def report(f: dict) -> str:
    s, n = f["settings"], len(f["tasks"])
    search = f["search"]
    lines = [
        "# The rescue family's headroom",
        "",
        f"{n} sampled tasks of the `{s['family']}` family (catalog seed {s['catalog_seed']}); every policy the",
        f"deterministic linear-Gaussian policy on the `rich` features ({f['weights']} weights), success on each",
        f"task's {s['n_eval']} held-out evaluation starts unless said (95% t-intervals over tasks).",
        "",
        "## Targets",
        "",
        "| target | measured | threshold | holds |",
        "|---|---|---|---|",
    ]
    for name, t in f["targets"].items():
        lines.append(
            f"| {name} | {t['value']:.3g} | {t['op']} {t['threshold']:g} | {'yes' if t['holds'] else '**no**'} |"
        )
    lines += ["", "## Success over the family", "", "| policy | mean success % |", "|---|---|"]
    lines += [f"| {LABELS[k]} | {_pct(v)} |" for k, v in f["success"].items()]
    lines += [
        "",
        f"The previous task's θ* is read off the cross-performance matrix ({s['matrix_starts']} starts per cell) in "
        f"{s['orders']} sampled orders. The single best θ: CMA-ES on the family's mean success "
        f"({s['best_generations']} generations of {s['best_popsize']}, {s['best_starts']} starts per task) from "
        f"each of the {s.get('best_restarts', 1)} best of {s.get('single_starts', 0) + 2} screened starts (the "
        f"best θ*_i of the matrix, the mean θ*, fixed controllers up to high gains); "
        f"{search['best_single_episodes']} episodes in all.",
        "",
        "## How θ* was found, and what it cost",
        "",
        f"`sarl/experiments/tuning.py` on tuning starts (a seed stream no evaluation uses): a structured sweep, then "
        f"CMA-ES over all {f['weights']} weights. Per task {stats.fmt(search['episodes_per_task'])} episodes, "
        f"{stats.fmt(search['seconds_per_task'])} s.",
        "",
        "## Low rank",
        "",
        "Share of the θ*'s variance (centred) in the first k directions: "
        + ", ".join(f"k={k + 1}: {v:.3f}" for k, v in enumerate(f["variance_explained"])),
        "",
        f"## Each factor on its own ({s['effect_tasks']} tasks, {s['effect_starts']} starts, every other factor off)",
        "",
        "| factor | mean θ* | θ_u |",
        "|---|---|---|",
    ]
    lines += [f"| {k} | {v['mean_theta_star']:.0%} | {v['pi_u']:.0%} |" for k, v in f["effects"].items()]
    lines += ["", "## Per task", "", "| task | factors | θ*_t | θ_u | mean θ* | best θ | previous θ* | regression |",
              "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for t in f["tasks"]:
        d = t["descriptor"]
        factors = (f"μ=({10 ** d[0]:.2g},{10 ** d[1]:.2g}) gains=({d[4]:.2f},{d[5]:.2f}) b={d[6]:+.2f} "
                   f"lat={d[7]:.0f} load={d[8]:.1f} limit={d[9]:.0f}")  # fmt: skip
        cells = [f"{t[k]['success_rate']:.0%}" for k in ("theta_star", "pi_u", "mean_theta_star", "best_single")]
        lines.append(f"| {t['name']} | {factors} | {' | '.join(cells)} | {t['previous_theta_star']:.0%} | "
                     f"{t['regression']['success_rate']:.0%} |")  # fmt: skip
    lines += ["", f"Plots: {', '.join(f['plots'])}.", f"Took {f['seconds_this_run']:.0f} s this run."]
    return "\n".join(lines) + "\n"


def plots(f: dict, results: list[dict], out: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = np.array(f["matrix"]) * 100
    fig, ax = plt.subplots(figsize=(6.5, 5.5))
    image = ax.imshow(m, vmin=0, vmax=100, cmap="viridis")
    ax.set(xlabel="task j", ylabel="θ*_i of task i", title="J_j(θ*_i): success % (cross-performance)")
    fig.colorbar(image, ax=ax)
    fig.tight_layout()
    fig.savefig(out / "cross_matrix.png", dpi=100)
    plt.close(fig)

    keys = ("theta_star", "pi_u", "mean_theta_star", "best_single", "regression")
    order = np.argsort([t["theta_star"]["success_rate"] - t["mean_theta_star"]["success_rate"] for t in f["tasks"]])
    fig, (left, right) = plt.subplots(1, 2, figsize=(12, 3.8), gridspec_kw={"width_ratios": [3, 1]})
    x, width = np.arange(len(order)), 0.8 / len(keys)
    for k, key in enumerate(keys):
        left.bar(
            x + (k - 2) * width, [f["tasks"][i][key]["success_rate"] * 100 for i in order], width, label=LABELS[key]
        )
    left.set(xlabel="task (sorted by θ*_t − mean θ*)", ylabel="success %")
    left.legend(fontsize=7)
    share = f["variance_explained"]
    right.bar(np.arange(1, len(share) + 1), share)
    right.axhline(0.9, color="black", lw=0.8)
    right.set(xlabel="k directions", ylabel="share of θ* variance", ylim=(0, 1.02))
    fig.tight_layout()
    fig.savefig(out / "baselines_and_rank.png", dpi=100)
    plt.close(fig)
    return ["cross_matrix.png", "baselines_and_rank.png"]
