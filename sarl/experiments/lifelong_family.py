"""`sarl experiment lifelong-family`: the lifelong learners against every simple start on the rescue family,
at equal trajectories per task (docs/lifelong.md, "The study on the family").

Tasks: the first `tasks` tasks the family report tuned (`results/family`), met in a random order per seed.
Every method of `chains.py` runs one chain per seed and base learner (study ``family``); the oracle (the report's θ*_t)
is evaluated once, since it does not depend on the order. Figures per task, as LPG-FTW's paper reports
them: Start (before any trajectory of the task), Tune (after its `budget` trajectories), Update (after the
basis update; the single-task learners' Tune), Final (after the last task), AUC (the trapezoid mean of the
evaluation curve over the budget) and Continual World's normalized forward transfer against scratch,
(AUC − AUC_scratch) / (1 − AUC_scratch) per task where AUC_scratch < 1. Averages are per-seed means over
tasks with 95% t-intervals over seeds; differences are paired by seed. Ablations (the first
`ablation_tasks` of each order): LPG-FTW's k, the tasks after which L is frozen, zero-shot off, and
PG-ELLA's zero-shot off.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from sarl.experiments import stats
from sarl.experiments.chains import FED, LIFELONG, OUTSIDE_STARTS, STUDIES, ChainJob, family_task
from sarl.experiments.runner import ExperimentError, Profile
from schemas.messages import TaskSpec

#: The family report whose θ*_t (the oracle) and single best θ the study starts from.
FAMILY_REPORT = Path(__file__).resolve().parents[2] / "results" / "family" / "results.json"
MAIN = ("scratch", "zero", "previous", "mean", "single-best", "regression", "pg-ella", "lpg-ftw")
NAIVE = ("previous", "mean", "single-best")
FIGURES = ("start", "tune", "update", "final", "auc")
#: LPG-FTW's settings in the study, beyond k and base (docs/lifelong.md, "The residual").
LPG_FTW: dict = {}
#: (label, method, ChainJob changes) of the ablations; the reference is the method with the study's
#: settings (for lpg-ftw, `LPG_FTW`, which a change's `learner` entries override).
ABLATIONS = (
    ("k=1", "lpg-ftw", {"k": 1}),
    ("k=2", "lpg-ftw", {"k": 2}),
    ("k=5", "lpg-ftw", {"k": 5}),
    ("L frozen after 5 tasks", "lpg-ftw", {"learner": {"update_tasks": 5}}),
    ("zero-shot off", "lpg-ftw", {"learner": {"zero_shot": False}}),
    ("zero-shot weighted by success", "lpg-ftw", {"learner": {"zero_shot_weights": "success"}}),
    ("residual outside L's span", "lpg-ftw", {"learner": {"outside_sigma": 0.5, "residual": True}}),
    ("PG-ELLA zero-shot off", "pg-ella", {"learner": {"zero_shot": False}}),
    # the criterion study's: each of LPG-FTW's departures from its authors' code, and PG-ELLA's only-solved basis
    ("fixed k", "lpg-ftw", {"learner": {"grow": False}}),
    ("fold of the last session", "lpg-ftw", {"learner": {"fold_rollouts": 0}}),
    ("every task in L", "lpg-ftw", {"learner": {"fold": "task"}}),
    ("no fallback", "lpg-ftw", {"learner": {"fallback": False}}),
    ("PG-ELLA with every task in L", "pg-ella", {"learner": {"fold": "session"}}),
)
#: The fixed-budget study's ablations (the first eight) and the criterion study's (the rest).
BUDGET_ABLATIONS = tuple(a[0] for a in ABLATIONS[:8])
CRITERION_ABLATIONS = tuple(a[0] for a in ABLATIONS[8:])


#: The criterion study's base learner and training reward (docs/lifelong.md, "Train to criterion"): CMA-ES from
#: θ_u with its first covariance on the controller's weights and constants, under the progress reward (the
#: potential-based shaping that keeps the optimal policies; the paper's reward is flat until a success).
CRITERION_PG = {"cma_other_variance": 0.05}
CRITERION_BASE, CRITERION_REWARD, CHECK_STARTS = "cma-es", "progress", 10
#: PG-ELLA's settings in the criterion study: only tasks that met the criterion enter L (docs/pgella.md);
#: LPG-FTW as its authors build it (a basis grown to k columns, a fold of ten fresh rollouts), only solved tasks
#: in L likewise, and a basis task without progress falling back to a search of all of θ; over `LPG_FTW`.
CRITERION_PG_ELLA = {"fold": "solved"}
CRITERION_LPG_FTW = {"grow": True, "fold": "solved", "fallback": True, "fold_rollouts": 10}


def settings(profile: Profile) -> dict:
    out = _budget_settings(profile)
    if profile.criterion is not None:
        quick = profile.quick
        out.update(criterion=profile.criterion, check_every=2 if quick else profile.check_every,
                   n_check=1 if quick else CHECK_STARTS, budget=4 if quick else profile.cap, bases=[CRITERION_BASE],
                   reward=CRITERION_REWARD, pg={**out["pg"], **CRITERION_PG},
                   ablations=[] if quick else list(CRITERION_ABLATIONS),
                   pg_ella=CRITERION_PG_ELLA, lpg_ftw={**out["lpg_ftw"], **CRITERION_LPG_FTW})  # fmt: skip
        if not quick:
            out["eval_every"] = 50 if profile.cap % 50 == 0 else profile.cap
    return out


def _budget_settings(profile: Profile) -> dict:
    if profile.quick:
        out = {"tasks": 3, "budget": 4, "eval_every": 2, "n_eval": 1, "k": 1, "pg": {"batch_size": 2},
               "bases": ["pgpe"], "lpg_ftw": LPG_FTW, "ablation_tasks": 3, "ablations": ["zero-shot off"],
               "ablation_seeds": profile.seeds}  # fmt: skip
    else:  # PGPE: the one base learner that learns a family task's correction within the budget (docs/lifelong.md)
        out = {"tasks": 30, "budget": 40, "eval_every": 20, "n_eval": 20, "k": 3, "pg": {}, "bases": ["pgpe"],
               "lpg_ftw": LPG_FTW, "ablation_tasks": 10, "ablations": list(BUDGET_ABLATIONS),
               "ablation_seeds": min(profile.seeds, 3)}  # fmt: skip
    if profile.tasks is not None:
        out["tasks"] = profile.tasks
        out["ablation_tasks"] = min(out["ablation_tasks"], profile.tasks)
    return out


def family_report(path: Path = FAMILY_REPORT) -> tuple[dict[int, list], list]:
    """({task: θ*_t}, the single best θ) of the family report at `path`, checked against today's family:
    ExperimentError naming the file when it is missing or was made on other tasks (the whole TaskSpec where
    the report keeps it, its descriptor in reports from before it did)."""
    if not path.exists():
        raise ExperimentError(f"the study on the family starts from the family report {path}, which is missing: "
                              "make it with `sarl experiment family --out results/family`")  # fmt: skip
    f = json.loads(path.read_text())
    for t in f["tasks"]:
        today = family_task(t["task"])
        if "spec" in t:
            same = TaskSpec.model_validate(t["spec"]) == today
        else:
            same = tuple(t["descriptor"]) == today.descriptor
        if not same:
            raise ExperimentError(f"{path}: task {t['task']} was tuned on another draw of the family (its "
                                  "task differs from today's): run `sarl experiment family` again")  # fmt: skip
    return {t["task"]: t["theta"] for t in f["tasks"]}, f["best_single_theta"]


def task_orders(profile: Profile) -> list[tuple[int, ...]]:
    """Per seed, the study's tasks in the order its chains meet them. The order of all the profile's tasks is
    drawn first and then cut, so `--tasks N` chains are the first N tasks of the full study's (as in the
    friction study, docs/experiments.md)."""
    stars, _ = family_report()
    tasks = sorted(stars)[: settings(replace(profile, tasks=None))["tasks"]]
    permutation = lambda seed: np.random.default_rng(seed).permutation(len(tasks))  # noqa: E731
    n = settings(profile)["tasks"]
    return [tuple(tasks[i] for i in permutation(seed))[:n] for seed in range(profile.seeds)]


def jobs(profile: Profile) -> list[ChainJob]:
    s, (stars, best) = settings(profile), family_report()
    orders = task_orders(profile)
    common = {"budget": s["budget"], "eval_every": s["eval_every"], "n_eval": s["n_eval"], "k": s["k"], "pg": s["pg"]}
    if "criterion" in s:
        common.update(criterion=s["criterion"], check_every=s["check_every"], n_check=s["n_check"], reward=s["reward"])
    as_tuple = lambda theta: tuple(map(tuple, theta))  # noqa: E731 (hashable, for the job's identity)
    # The oracle is evaluated, not trained, so one chain over every task any order meets serves all seeds
    # (the full study's orders are permutations of one set: that chain is seed 0's order)
    every = tuple(dict.fromkeys(t for order in orders for t in order))
    out = [ChainJob("oracle", "reinforce", 0, every, **common, oracle=tuple(as_tuple(stars[t]) for t in every))]
    # over the services, only the methods a learner runs as its own settings (the others set starts from outside)
    methods = [m for m in MAIN if not (profile.over_services and m in OUTSIDE_STARTS)]

    def chain(method: str, base: str, seed: int, tasks: tuple, change: dict, variant: str = "") -> ChainJob:
        extra = {"single_best": as_tuple(best)} if method == "single-best" else {}
        own = {"lpg-ftw": s["lpg_ftw"], "pg-ella": s.get("pg_ella", {})}.get(method, {})
        learner = {**own, **change.get("learner", {})}
        return ChainJob(method, base, seed, tasks, **{**common, **change, "learner": learner}, **extra,
                        variant=variant, over_services=profile.over_services, study="family")  # fmt: skip

    ablations = [] if profile.over_services else [a for a in ABLATIONS if a[0] in s["ablations"]]
    # Trained to criterion, the base learner's chains first, every seed's: its row is the first thing the
    # study measures (can it reach every kind?) and every transfer figure's reference
    if "criterion" in s:
        out += [chain("scratch", base, seed, order, {}) for base in s["bases"] for seed, order in enumerate(orders)]
        methods = [m for m in methods if m != "scratch"]
    # Seed by seed (a run cut short has every method on its first seeds), LPG-FTW's chains last: the
    # other methods' finished chains do not depend on its settings, and a resume keeps them (runner.py).
    for last in (False, True):
        for seed, order in enumerate(orders):
            for base, method in [(b, m) for b in s["bases"] for m in methods if (m == "lpg-ftw") == last]:
                out.append(chain(method, base, seed, order, {}))
        for label, method, change in [a for a in ablations if (a[1] == "lpg-ftw") == last]:
            for seed in range(s["ablation_seeds"]):
                out.append(chain(method, s["bases"][0], seed, orders[seed][: s["ablation_tasks"]], change, f" {label}"))
    if "criterion" in s and not profile.over_services:  # the upper-bound arm: each lifelong learner fed θ*_t
        for seed, order in enumerate(orders):
            for fed in FED:
                own = {"lpg-ftw-fed": s["lpg_ftw"], "pg-ella-fed": s.get("pg_ella", {})}[fed]
                out.append(ChainJob(fed, s["bases"][0], seed, order, **common, learner=dict(own), study="family",
                                    oracle=tuple(as_tuple(stars[t]) for t in order)))  # fmt: skip
    return out


# ------------------------------------------------------------------------------------- analysis


def task_figures(result: dict) -> dict[int, dict[str, float]]:
    """Per task of one chain: start, tune, update, final, auc (success rates)."""
    final = {r["task"]: r["success_rate"] for r in result["final"]}
    out = {}
    for r in result["tasks"]:
        at, y = np.asarray(r["at"], np.float64), np.array([e["success_rate"] for e in r["curve"]])
        auc = float(np.sum((y[1:] + y[:-1]) / 2 * np.diff(at)) / (at[-1] - at[0]))
        update = r["update"]["success_rate"] if "update" in r else float(y[-1])
        out[r["task"]] = {"start": float(y[0]), "tune": float(y[-1]), "update": update, "final": final[r["task"]],
                          "auc": auc}  # fmt: skip
        if "solved" in r:  # trained to criterion (lifelong_criterion.py)
            out[r["task"]].update(solved=bool(r["solved"]), trajectories=r["trajectories"],
                                  check_episodes=r["check_episodes"])  # fmt: skip
    return out


def by_label(results: list[dict], variant: str = "") -> dict[str, dict[int, dict[int, dict]]]:
    """label (method/base) -> seed -> task -> figures, for the chains of `variant` (the oracle left out:
    `analyze` puts its one chain under every seed)."""
    out: dict[str, dict[int, dict[int, dict]]] = {}
    for r in results:
        j = r["job"]
        if j["variant"] == variant and j["method"] != "oracle":
            out.setdefault(f"{j['method']}/{j['base']}", {})[j["seed"]] = task_figures(r)
    return out


def _seed_means(chains: dict[int, dict[int, dict]], figure: str, orders: list[tuple]) -> list[float]:
    return [float(np.mean([chains[s][t][figure] for t in orders[s] if t in chains[s]])) for s in sorted(chains)]


def _forward_transfer(chains: dict, scratch: dict, orders: list[tuple]) -> dict:
    """Continual World's normalized forward transfer against scratch, per seed the mean over the tasks
    where scratch's AUC < 1 (elsewhere it is undefined); `undefined` counts those left out."""
    per_seed, undefined = [], 0
    for s in sorted(set(chains) & set(scratch)):
        ft = []
        for t in orders[s]:
            ref = scratch[s][t]["auc"]
            if ref >= 1.0:
                undefined += 1
                continue
            ft.append((chains[s][t]["auc"] - ref) / (1.0 - ref))
        if ft:
            per_seed.append(float(np.mean(ft)))
    return {**stats.interval(per_seed), "undefined": undefined}


def analyze(results: list[dict], profile: Profile) -> dict:
    s, orders = settings(profile), task_orders(profile)
    chains = by_label(results)
    oracle = task_figures(next(r for r in results if r["job"]["method"] == "oracle"))
    chains["oracle"] = {seed: oracle for seed in range(profile.seeds)}
    summary = {label: {f: stats.interval(_seed_means(c, f, orders)) for f in FIGURES} for label, c in chains.items()}
    late = [tuple(o[max(s["k"], 2) :]) for o in orders]  # where a zero-shot start can apply: k columns
    for label, c in chains.items():
        scratch = chains.get(f"scratch/{label.split('/')[-1]}", chains.get(f"scratch/{s['bases'][0]}"))
        summary[label]["forward_transfer"] = _forward_transfer(c, scratch, orders)
        summary[label]["start_after_first"] = stats.interval(_seed_means(c, "start", late)) if late[0] else None
    others = [label for label in chains if label.split("/")[0] not in ("pg-ella", "lpg-ftw")]
    comparisons = {}
    for lifelong in [label for label in chains if label.split("/")[0] in ("pg-ella", "lpg-ftw")]:
        for other in [*others, *[x for x in chains if x.startswith("pg-ella") and x != lifelong]]:
            comparisons[f"{lifelong} - {other}"] = _paired(chains[lifelong], chains[other], orders)
    figures = {
        "settings": s,
        "family": "rescue",
        "tasks": list(orders[0]),
        "orders": [list(o) for o in orders],
        "summary": summary,
        "comparisons": comparisons,
        "ablations": _ablations(results, s, orders),
        "task_means": {label: stats.task_means(c) for label, c in chains.items()},
    }
    if "criterion" in s:
        from sarl.experiments import lifelong_criterion as lc

        base, cap = s["bases"][0], s["budget"]
        trained = [label for label in chains if label != "oracle" and label.split("/")[0] not in FED]
        figures["criterion"] = {label: lc.summary(chains[label], orders, cap) for label in trained}
        for label, c in figures["criterion"].items():  # do two orders' solutions of a task agree?
            c["agreement"] = lc.agreement(results, label, STUDIES["family"].features)
            if label.split("/")[0] in LIFELONG:  # why a basis start or Final falls short
                c["basis_fit"] = lc.basis_fit(results, label)
            if f"scratch/{base}" in chains and label != f"scratch/{base}":
                c["below_user"] = lc.below_user(chains[label], chains[f"scratch/{base}"], orders)
        figures["late_start"] = {
            label: stats.interval(lc.late_figure(c, orders, "start", cap)) for label, c in chains.items()
        }
        scratch = figures["criterion"].get(f"scratch/{base}")
        figures["targets"] = {**(lc.base_learner_target(scratch) if scratch else {}),
                              **lc.targets(chains, orders, base, cap)}  # fmt: skip
    else:
        figures["targets"] = targets(figures)
    return figures


def _paired(a: dict, b: dict, orders: list[tuple]) -> dict:
    """Per figure, a minus b paired by seed (the seeds both ran)."""
    seeds = sorted(set(a) & set(b))
    a, b = {x: a[x] for x in seeds}, {x: b[x] for x in seeds}
    return {f: stats.paired(_seed_means(a, f, orders), _seed_means(b, f, orders)) for f in FIGURES}


def _ablations(results: list[dict], s: dict, orders: list[tuple]) -> dict:
    """Per ablation: the variant minus its reference (LPG-FTW or PG-ELLA with the defaults) on the same
    first `ablation_tasks` tasks, paired by seed."""
    main, out = by_label(results), {}
    first = [tuple(o[: s["ablation_tasks"]]) for o in orders]
    for label, method, _ in [a for a in ABLATIONS if a[0] in s["ablations"]]:
        variant = by_label(results, f" {label}").get(f"{method}/{s['bases'][0]}")
        reference = main.get(f"{method}/{s['bases'][0]}")
        if not variant or not reference:
            continue
        out[label] = _paired(variant, reference, first)
    return out


def targets(f: dict) -> dict:
    """The study's goals: {name: {value, threshold, holds, op}} (docs/experiments.md, "Lifelong on the family")."""
    base = f["settings"]["bases"][0]
    summary, comparisons = f["summary"], f["comparisons"]
    lifelong = [x for x in (f"lpg-ftw/{base}", f"pg-ella/{base}") if x in summary]
    best = max(lifelong, key=lambda x: summary[x]["auc"]["mean"])
    out = {}
    for naive in [n for n in NAIVE if f"{best} - {n}/{base}" in comparisons]:  # (over the services: two)
        for figure in ("start", "auc"):
            d = comparisons[f"{best} - {naive}/{base}"][figure]
            out[f"{best} minus {naive} at {figure}"] = (d["mean"], ">=", 0.10)
            out[f"{best} minus {naive} at {figure}, interval low"] = (np.nan_to_num(d["low"], nan=-1.0), ">", 0.0)
    zero_shot = summary[f"lpg-ftw/{base}"]["start"]["mean"]
    out["lpg-ftw start over the oracle's"] = (zero_shot / max(summary["oracle"]["start"]["mean"], 1e-9), ">=", 0.8)
    regression = comparisons.get(f"lpg-ftw/{base} - regression/{base}")
    if regression:
        out["lpg-ftw start minus the regression's"] = (regression["start"]["mean"], ">", 0.0)
    for x in lifelong:
        out[f"{x} |final - tune|"] = (abs(summary[x]["final"]["mean"] - summary[x]["tune"]["mean"]), "<=", 0.02)
    out["lpg-ftw tune minus pg-ella's"] = (comparisons[f"lpg-ftw/{base} - pg-ella/{base}"]["tune"]["mean"], ">=", 0.0)
    verdict = {">=": lambda v, t: v >= t, ">": lambda v, t: v > t, "<=": lambda v, t: v <= t}
    return {name: {"value": v, "threshold": t, "op": op, "holds": bool(verdict[op](v, t))}
            for name, (v, op, t) in out.items()}  # fmt: skip


def settings_text(f: dict) -> str:
    s = f["settings"]
    return (f"{len(f['tasks'])} tasks of the rescue family per chain, {f['profile']['seeds']} seeds (task orders), "
            f"{s['budget']} trajectories per task for every method ({', '.join(s['bases'])} base learner, k = "
            f"{s['k']}), evaluated every {s['eval_every']} on {s['n_eval']} held-out starts (deterministic policy, "
            "the paper's reward, success within the task's time limit; training under `exit`). Means over seeds "
            "of per-seed task averages, 95% t-intervals over seeds. The oracle is the family report's θ*_t, "
            "evaluated and not trained.")  # fmt: skip
