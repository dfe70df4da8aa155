"""`sarl experiment lifelong`: PG-ELLA against the base learner from θ_u and naive transfer, at equal
numbers of trajectories (docs/experiments.md, "Lifelong").

Tasks: the five paper tasks and 30 sampled tasks of the `skid` family (catalog seed 0), met in a random
order per seed. Every method × base learner runs one chain per seed (`chains.py`, study ``friction``; the
study on the rescue family is `sarl experiment lifelong-family`, lifelong_family.py). Figures per task:
start (0 trajectories), jumpstart (the first evaluation after the first `eval_every` trajectories), AUC
(the trapezoid mean of the evaluation curve over the budget) and final, as success rate and return. Averages
are per-seed means over tasks, with 95% t-intervals over seeds; PG-ELLA's differences to each baseline are
paired on (seed, task). Ablations (REINFORCE base, the first `ablation_tasks` of each order): k, the
number of tasks observed before new tasks are only encoded, and the three weak points' alternatives.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sarl.experiments import stats
from sarl.experiments.chains import ChainJob
from sarl.experiments.over_services import run_lifelong_chain
from sarl.experiments.runner import Experiment, Profile

#: The friction study's methods and base learners (chains.py has every method of both studies).
METHODS = ("scratch", "previous", "mean", "pg-ella")
BASES = ("reinforce", "enac")
#: (label, ChainJob changes) of the PG-ELLA ablations; "" is the reference (k = 3, the defaults).
ABLATIONS = (
    ("k=1", {"k": 1}),
    ("k=2", {"k": 2}),
    ("k=4", {"k": 4}),
    ("observe 2", {"learner": {"observe_tasks": 2}}),
    ("observe 5", {"learner": {"observe_tasks": 5}}),
    ("warm start spread", {"learner": {"warm_start": "spread"}}),
    ("seeding residual", {"learner": {"seeding": "residual"}}),
    ("Γ not normalized", {"learner": {"normalize_hessian": False}}),
    ("spread + residual", {"learner": {"warm_start": "spread", "seeding": "residual"}}),
)
QUANTITIES = ("success_rate", "mean_return")
FIGURES = ("start", "jumpstart", "auc", "final")


def _settings(profile: Profile) -> dict:
    s = _profile_settings(profile)
    if profile.tasks is not None:
        s["ablation_tasks"] = min(s["ablation_tasks"], profile.tasks)
    return s


def _profile_settings(profile: Profile) -> dict:
    if profile.quick:
        return {
            "sampled": 1,
            "budget": 10,
            "eval_every": 5,
            "n_eval": 1,
            "ablation_tasks": 3,
            "ablations": 2,
            "ablation_seeds": profile.seeds,
        }
    return {
        "sampled": 30,
        "budget": 20,
        "eval_every": 10,
        "n_eval": 5,
        "ablation_tasks": 10,
        "ablations": len(ABLATIONS),
        "ablation_seeds": min(profile.seeds, 3),
    }


def task_orders(profile: Profile) -> list[tuple[int, ...]]:
    """Per seed, the task indices in the order the chains meet them (paper tasks 1-5 first in the `skid`
    catalog of seed 0, chains.STUDIES)."""
    s = _settings(profile)
    tasks = [1, 3, 6] if profile.quick else list(range(1, 6 + s["sampled"]))
    # the order of all the tasks, cut after it is drawn: `--tasks N` chains are the first N tasks of the full ones
    orders = [
        tuple(tasks[i] for i in np.random.default_rng(seed).permutation(len(tasks))) for seed in range(profile.seeds)
    ]
    return [order[: profile.tasks] for order in orders]


def jobs(profile: Profile) -> list[ChainJob]:
    s = _settings(profile)
    orders = task_orders(profile)
    common = {
        "budget": s["budget"],
        "eval_every": s["eval_every"],
        "n_eval": s["n_eval"],
        "over_services": profile.over_services,
        "study": "friction",
    }
    out = [
        ChainJob(method, base, seed, orders[seed], **common)
        for base in BASES
        for method in METHODS
        for seed in range(profile.seeds)
    ]
    if profile.over_services:  # the main comparison only: the ablations stay in process
        return out
    for label, change in ABLATIONS[: s["ablations"]]:
        for seed in range(s["ablation_seeds"]):
            tasks = orders[seed][: s["ablation_tasks"]]
            out.append(ChainJob("pg-ella", "reinforce", seed, tasks, **common, **change, variant=f" {label}"))
    return out


# ------------------------------------------------------------------------------------- analysis


def per_task(record: dict, quantity: str) -> dict[str, float]:
    """start, jumpstart, auc, final of one task's evaluation curve."""
    at = np.asarray(record["at"], dtype=np.float64)
    y = np.array([e[quantity] for e in record["curve"]])
    auc = float(np.sum((y[1:] + y[:-1]) / 2 * np.diff(at)) / (at[-1] - at[0]))
    return {"start": float(y[0]), "jumpstart": float(y[1]), "auc": auc, "final": float(y[-1])}


def _group(results: list[dict]) -> dict[str, dict[int, list[dict]]]:
    """label (method/base+variant) -> seed -> task records in chain order."""
    out: dict[str, dict[int, list[dict]]] = {}
    for r in results:
        j = r["job"]
        out.setdefault(f"{j['method']}/{j['base']}{j['variant']}", {})[j["seed"]] = r["tasks"]
    return out


def _seed_means(chains: dict[int, list[dict]], quantity: str, figure: str, n_tasks: int | None = None) -> list:
    return [float(np.mean([per_task(t, quantity)[figure] for t in chains[s][:n_tasks]])) for s in sorted(chains)]


def _diff_by_seed(a: dict, b: dict, quantity: str, figure: str, n_tasks: int | None = None) -> dict:
    seeds = sorted(set(a) & set(b))
    return stats.paired(
        _seed_means({s: a[s] for s in seeds}, quantity, figure, n_tasks),
        _seed_means({s: b[s] for s in seeds}, quantity, figure, n_tasks),
    )


def _diff_by_task(a: dict, b: dict, quantity: str, figure: str) -> dict[int, dict]:
    """Per task index: the paired difference over seeds."""
    values: dict[int, tuple[list, list]] = {}
    for seed in sorted(set(a) & set(b)):
        for ta, tb in zip(a[seed], b[seed], strict=True):
            pair = values.setdefault(ta["task"], ([], []))
            pair[0].append(per_task(ta, quantity)[figure])
            pair[1].append(per_task(tb, quantity)[figure])
    return {task: stats.paired(*pair) for task, pair in sorted(values.items())}


def _reverse(chains: list[dict]) -> dict:
    """PG-ELLA's θ = L s re-evaluated after the last task (Final) against its figure when its task ended
    (Update)."""
    by_seed: dict[str, list[float]] = {"success_rate": [], "mean_return": [], "forgetting": []}
    for r in chains:
        ended = {t["task"]: t["update"] for t in r["tasks"] if "update" in t}
        later = [x for x in r["final"] if x["task"] in ended and "theta" in x]
        if not later:
            continue
        ds = [x["success_rate"] - ended[x["task"]]["success_rate"] for x in later]
        by_seed["success_rate"].append(float(np.mean(ds)))
        by_seed["mean_return"].append(
            float(np.mean([x["mean_return"] - ended[x["task"]]["mean_return"] for x in later]))
        )
        by_seed["forgetting"].append(float(np.mean(np.maximum(0.0, -np.array(ds)))))
    return {k: stats.interval(v) for k, v in by_seed.items()}


def analyze(results: list[dict], profile: Profile) -> dict:
    s = _settings(profile)
    main_runs = [r for r in results if not r["job"]["variant"]]
    main, variants = _group(main_runs), _group([r for r in results if r["job"]["variant"]])
    summary = {
        label: {q: {f: stats.interval(_seed_means(chains, q, f)) for f in FIGURES} for q in QUANTITIES}
        for label, chains in main.items()
    }
    comparisons = {}
    for base in BASES:
        pg = main[f"pg-ella/{base}"]
        for other in ("scratch", "previous", "mean"):
            b = main[f"{other}/{base}"]
            comparisons[f"pg-ella/{base} - {other}/{base}"] = {
                q: {f: _diff_by_seed(pg, b, q, f) for f in FIGURES} for q in QUANTITIES
            }
    per_task_vs_mean = {
        base: {
            str(task): diff
            for task, diff in _diff_by_task(
                main[f"pg-ella/{base}"], main[f"mean/{base}"], "success_rate", "jumpstart"
            ).items()
        }
        for base in BASES
    }
    task_means = {label: stats.task_means(_figures_by_task(chains)) for label, chains in main.items()}
    reference = main["pg-ella/reinforce"]
    ablations = {}
    for label, _ in ABLATIONS[: s["ablations"]]:
        variant = variants.get(f"pg-ella/reinforce {label}")
        if variant:
            ablations[label] = {
                q: {
                    f: _diff_by_seed(variant, reference, q, f, s["ablation_tasks"])
                    for f in ("jumpstart", "auc", "final")
                }
                for q in QUANTITIES
            }
    basis = {
        f"{r['job']['method']}/{r['job']['base']}{r['job']['variant']}/{r['job']['seed']}": r["basis"]["effective_rank"]
        for r in results
        if "basis" in r
    }
    return {
        "settings": s,
        "tasks": list(task_orders(profile)[0]),
        "summary": summary,
        "comparisons": comparisons,
        "per_task_jumpstart_vs_mean": per_task_vs_mean,
        "task_means": task_means,
        "reverse_transfer": {
            base: _reverse([r for r in main_runs if r["job"]["method"] == "pg-ella" and r["job"]["base"] == base])
            for base in BASES
        },
        "ablations": ablations,
        "effective_rank": basis,
    }


def _figures_by_task(chains: dict[int, list[dict]]) -> dict[int, dict[int, dict[str, float]]]:
    """seed -> task -> each figure's success rate."""
    return {seed: {t["task"]: per_task(t, "success_rate") for t in records} for seed, records in chains.items()}


# ------------------------------------------------------------------------------------- report


def report(f: dict) -> str:
    s = f["settings"]
    lines = [
        "# Lifelong: PG-ELLA against scratch and naive transfer",
        "",
        f"{len(f['tasks'])} tasks per chain, {f['profile']['seeds']} seeds (task orders), {s['budget']} trajectories "
        f"per task, evaluated every {s['eval_every']} on {s['n_eval']} held-out starts (deterministic policy, the "
        "paper's reward; training under `exit`). Means over seeds of per-seed task averages, 95% t-intervals over "
        "seeds. The paper ran no such study (its PG-ELLA runs failed).",
        "",
        "Run through the services (`--over-services`: one `sarl up --sync` per chain; evaluation returns under "
        "the training reward)."
        if f["profile"].get("over_services")
        else "Run in process (the services' rollout and consume).",
        "",
        "## Success rate (%)",
        "",
        "| method | start | jumpstart | AUC | final |",
        "|---|---|---|---|---|",
    ]
    for label, m in f["summary"].items():
        lines.append(f"| {label} | " + " | ".join(stats.fmt(m["success_rate"][x], 100) for x in FIGURES) + " |")
    lines += [
        "",
        "## Return (the evaluation's reward: the paper's in process, the training reward over the services)",
        "",
        "| method | start | jumpstart | AUC | final |",
        "|---|---|---|---|---|",
    ]
    for label, m in f["summary"].items():
        lines.append(f"| {label} | " + " | ".join(stats.fmt(m["mean_return"][x]) for x in FIGURES) + " |")
    lines += [
        "",
        "## PG-ELLA minus each baseline (paired by seed and task)",
        "",
        "| comparison | jumpstart success (pts) | AUC success (pts) | final success (pts) "
        "| jumpstart return | AUC return |",
        "|---|---|---|---|---|---|",
    ]
    for label, c in f["comparisons"].items():
        cells = [stats.fmt_marked(c["success_rate"][x], 100) for x in ("jumpstart", "auc", "final")]
        cells += [stats.fmt_marked(c["mean_return"][x]) for x in ("jumpstart", "auc")]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "`*`: the interval excludes zero.",
        "",
        "## Reverse transfer (PG-ELLA's θ = L s after the last task, minus when its task ended)",
        "",
    ]
    for base, r in f["reverse_transfer"].items():
        if r["success_rate"]["n"]:
            lines.append(
                f"- {base}: success {stats.fmt(r['success_rate'], 100)} pts, return {stats.fmt(r['mean_return'])}, "
                f"forgetting {stats.fmt(r['forgetting'], 100)} pts"
            )
    if f["ablations"]:
        lines += [
            "",
            f"## Ablations (REINFORCE base, first {s['ablation_tasks']} tasks, {s['ablation_seeds']} seeds; "
            "variant minus k = 3 defaults)",
            "",
            "| variant | jumpstart success (pts) | AUC success (pts) | jumpstart return | AUC return |",
            "|---|---|---|---|---|",
        ]
        for label, a in f["ablations"].items():
            cells = [stats.fmt_marked(a["success_rate"][x], 100) for x in ("jumpstart", "auc")]
            cells += [stats.fmt_marked(a["mean_return"][x]) for x in ("jumpstart", "auc")]
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
    ranks = f["effective_rank"]
    if ranks:
        lines += [
            "",
            "Effective rank of the final L (singular values above 1% of the largest): "
            + ", ".join(f"{k} {v}" for k, v in sorted(ranks.items()))
            + ".",
        ]
    lines += ["", f"Plots: {', '.join(f['plots'])}.", f"Took {f['seconds_this_run']:.0f} s this run."]
    return "\n".join(lines) + "\n"


def plots(f: dict, results: list[dict], out: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = _group(results)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, base in zip(axes, BASES, strict=True):
        for method in METHODS:
            chains = groups.get(f"{method}/{base}", {})
            if not chains:
                continue
            curve = np.mean([[per_task(t, "success_rate")["jumpstart"] for t in chains[s]] for s in chains], axis=0)
            ax.plot(np.arange(1, len(curve) + 1), stats.moving_average(curve, 5) * 100, label=method)
        ax.set_title(f"jumpstart success by task position ({base})")
        ax.set_xlabel("task position in the sequence")
        ax.legend()
    axes[0].set_ylabel("success after the first session, % (moving mean of 5)")
    fig.tight_layout()
    fig.savefig(out / "jumpstart_by_position.png", dpi=100)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(9, 4))
    labels = list(f["comparisons"])
    for offset, figure in enumerate(("jumpstart", "auc", "final")):
        vals = [f["comparisons"][k]["success_rate"][figure] for k in labels]
        x = np.arange(len(labels)) + (offset - 1) * 0.25
        ax.bar(
            x,
            [v["mean"] * 100 for v in vals],
            0.25,
            yerr=[np.nan_to_num(v["half"]) * 100 for v in vals],
            label=figure,
            capsize=3,
        )
    ax.axhline(0, color="black", lw=0.8)
    ax.set_xticks(np.arange(len(labels)), [k.replace(" - ", "\n- ") for k in labels], fontsize=7)
    ax.set_ylabel("PG-ELLA minus baseline, success pts (95% CI)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "pg_ella_differences.png", dpi=100)
    plt.close(fig)
    return ["jumpstart_by_position.png", "pg_ella_differences.png"]


EXPERIMENT = Experiment(
    name="lifelong",
    summary="PG-ELLA against scratch and naive transfer over 35 friction tasks (the rescue family: lifelong-family)",
    default_seeds=5,
    jobs=jobs,
    run_job=run_lifelong_chain,
    analyze=analyze,
    report=report,
    plots=plots,
)
