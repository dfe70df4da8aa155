"""The lifelong-family study trained to criterion (`--criterion`; docs/lifelong.md, "Train to criterion"): the
figures a fixed budget has no use for, and the study's targets (issue 38).

Per task of a chain (`chains._train_task`): solved (its check reached the criterion within the cap) and the
trajectories it took, censored at the cap when it was not solved. Per method, over each order's tasks: the
share solved and the median of the censored trajectories (the median of a censored sample is itself only
censored where more than half the tasks went unsolved); both also by kind (`rescue_family.fault_kind`).
Intervals are 95% t-intervals over orders; differences are paired by order.
"""

from __future__ import annotations

import math

import numpy as np

from sarl.experiments import stats
from sarl.experiments.chains import family_task
from services.world_control.rescue_family import FAULT_KINDS, fault_kind

#: The tasks of each order the targets are measured on: after the first 10 (a basis has something by then);
#: an order of 10 tasks or fewer (`--tasks`, the quick profile) is measured on all of its tasks.
LATE_FROM = 10

#: The success-rate figures `summary` gives by kind beside share solved and trajectories to criterion.
BY_KIND_FIGURES = ("start", "tune", "final", "auc")


def kinds(tasks: list[int]) -> dict[int, str]:
    return {t: fault_kind(family_task(t)) for t in tasks}


def _per_seed(chain: dict[int, dict], tasks: list[int], cap: int) -> dict[str, float]:
    """One order's share solved and median trajectories to criterion (censored at the cap) over `tasks`."""
    rows = [chain[t] for t in tasks if t in chain and "solved" in chain[t]]
    if not rows:
        return {}
    return {"solved": float(np.mean([r["solved"] for r in rows])),
            "trajectories": float(np.median([r["trajectories"] if r["solved"] else cap for r in rows])),
            "check_episodes": float(np.sum([r["check_episodes"] for r in rows]))}  # fmt: skip


def summary(chains: dict[int, dict[int, dict]], orders: list[tuple], cap: int) -> dict:
    """{solved, trajectories, check_episodes: intervals over orders, by_kind: {kind: {solved, trajectories,
    check_episodes, start, tune, final, auc, tasks}}} of one method's chains (seed -> task -> figures)."""
    kind_of = kinds(sorted({t for o in orders for t in o}))

    def over(select) -> dict:
        per = [_per_seed(chains[s], [t for t in orders[s] if select(t)], cap) for s in sorted(chains)]
        per = [p for p in per if p]
        if not per:
            return {}
        return {x: stats.interval([p[x] for p in per]) for x in ("solved", "trajectories", "check_episodes")}

    out = over(lambda t: True)
    out["by_kind"] = {}
    for kind in FAULT_KINDS:
        figures = over(lambda t, k=kind: kind_of[t] == k)
        if not figures:
            continue
        for x in BY_KIND_FIGURES:
            figures[x] = stats.interval([float(np.mean([chains[s][t][x] for t in orders[s] if kind_of[t] == kind]))
                                         for s in sorted(chains)])  # fmt: skip
        figures["tasks"] = sum(kind_of[t] == kind for t in orders[0])
        out["by_kind"][kind] = figures
    return out


def late_figure(chains: dict[int, dict[int, dict]], orders: list[tuple], figure: str, cap: int) -> list[float]:
    """Per order, the mean of `figure` (or the median censored trajectories) over tasks 11-30."""
    out = []
    for s in sorted(chains):
        late = orders[s][LATE_FROM:] if len(orders[s]) > LATE_FROM else orders[s]  # (a short profile: all)
        tasks = [t for t in late if t in chains[s]]
        if figure == "trajectories":
            censored = [chains[s][t]["trajectories"] if chains[s][t]["solved"] else cap for t in tasks]
            out.append(float(np.median(censored)))
        else:
            out.append(float(np.mean([chains[s][t][figure] for t in tasks])))
    return out


def targets(chains: dict[str, dict], orders: list[tuple], base: str, cap: int) -> dict:
    """Issue 38's targets over tasks 11-30 of each order: {name: {value, threshold, op, holds}}; the best
    lifelong learner is the one with the fewest trajectories to criterion there."""
    lifelong = [x for x in (f"pg-ella/{base}", f"lpg-ftw/{base}") if x in chains]
    scratch = chains.get(f"scratch/{base}")
    if not lifelong or scratch is None:
        return {}
    best = min(lifelong, key=lambda x: np.mean(late_figure(chains[x], orders, "trajectories", cap)))
    # paired by order: only the orders every compared method ran (all of them, once a study is complete)
    compared = [c for c in (best, f"scratch/{base}", f"single-best/{base}", f"regression/{base}", "oracle")
                if c in chains]  # fmt: skip
    common = set.intersection(*(set(chains[c]) for c in compared))
    chains = {c: {s: chains[c][s] for s in sorted(common)} for c in compared}
    scratch = chains[f"scratch/{base}"]
    mine, theirs = (late_figure(c, orders, "trajectories", cap) for c in (chains[best], scratch))
    ratio = [math.log(max(a, 1.0) / max(b, 1.0)) for a, b in zip(mine, theirs, strict=True)]
    r = stats.interval(ratio)
    out = {f"{best} trajectories to criterion over scratch's (log-ratio)": (r["mean"], "<=", math.log(1 / 3)),
           f"{best} log-ratio's interval, high end": (np.nan_to_num(r["high"], nan=1.0), "<", 0.0)}  # fmt: skip
    start = late_figure(chains[best], orders, "start", cap)
    if "oracle" in chains:
        oracle = float(np.mean(late_figure(chains["oracle"], orders, "start", cap)))
        out[f"{best} zero-shot Start over the oracle's"] = (float(np.mean(start)) / max(oracle, 1e-9), ">=", 0.8)
    for other, margin in ((f"single-best/{base}", 0.15), (f"regression/{base}", 0.0)):
        if other in chains:
            d = stats.paired(start, late_figure(chains[other], orders, "start", cap))
            name = f"{best} Start minus {other.split('/')[0]}'s"
            out[name] = (d["mean"], ">=" if margin else ">", margin)
            out[f"{name}, interval low"] = (np.nan_to_num(d["low"], nan=-1.0), ">", 0.0)
    mine, theirs = summary(chains[best], orders, cap), summary(scratch, orders, cap)
    out[f"{best} share solved minus scratch's"] = (mine["solved"]["mean"] - theirs["solved"]["mean"], ">=", 0.0)
    for kind, figures in mine["by_kind"].items():
        out[f"{best} share solved minus scratch's, {kind}"] = (
            figures["solved"]["mean"] - theirs["by_kind"][kind]["solved"]["mean"], ">=", 0.0)  # fmt: skip
    final, tune = (
        np.mean(late_figure(chains[best], orders, "final", cap)),
        np.mean(late_figure(chains[best], orders, "tune", cap)),
    )
    out[f"{best} Final minus Tune"] = (float(final - tune), ">=", -0.02)
    verdict = {">=": lambda v, t: v >= t, ">": lambda v, t: v > t, "<=": lambda v, t: v <= t, "<": lambda v, t: v < t}
    return {name: {"value": float(v), "threshold": t, "op": op, "holds": bool(verdict[op](v, t))}
            for name, (v, op, t) in out.items()}  # fmt: skip


def agreement(results: list[dict], label: str, features: str) -> dict:
    """How alike one method's solutions of a task are across orders: for every task solved in two orders, the
    cosine between their changes from θ_u (θ_t − θ_u, vec); their mean with a 95% t-interval over the pairs,
    and the pairs' count. Issue 38 measured 0.13 for PGPE at 40 trajectories."""
    from services.policies import user_theta

    theta_u = user_theta(features).reshape(-1)
    solved: dict[int, list[np.ndarray]] = {}
    for r in results:
        j = r["job"]
        if f"{j['method']}/{j['base']}" != label or j["variant"]:
            continue
        for t in r["tasks"]:
            if t.get("solved") and "theta" in t:  # (a chain over the services has no θ per task)
                solved.setdefault(t["task"], []).append(np.asarray(t["theta"]).reshape(-1) - theta_u)
    cosines = []
    for changes in solved.values():
        for i in range(len(changes)):
            for k in range(i + 1, len(changes)):
                a, b = changes[i], changes[k]
                norm = float(np.linalg.norm(a) * np.linalg.norm(b))
                if norm > 0:
                    cosines.append(float(a @ b) / norm)
    return {**stats.interval(cosines), "pairs": len(cosines)} if cosines else {"pairs": 0}


def basis_fit(results: list[dict], label: str) -> dict:
    """How well a lifelong chain's final L holds the solutions it folded (the solved tasks it trained: fold =
    solved takes no others, and a task solved at 0 trajectories is never trained): per order, the share of
    their centred θ's variance that span(L) holds, and the median distance from a θ_t to span(L) beside the
    median |θ_t| (the scale: these policies lose their success to a change of a few tenths); 95% t-intervals
    over orders. {} for a method without a basis."""
    per: dict[str, list[float]] = {"variance_in_span": [], "distance": [], "norm": []}
    for r in results:
        j = r["job"]
        if f"{j['method']}/{j['base']}" != label or j["variant"] or "basis" not in r:
            continue
        thetas = [np.asarray(t["theta"]).reshape(-1) for t in r["tasks"] if t.get("solved") and t["trajectories"]]
        if len(thetas) < 2:
            continue
        T, Q = np.array(thetas), np.linalg.qr(np.asarray(r["basis"]["L"]))[0]
        centred = T - T.mean(axis=0)
        per["variance_in_span"].append(float(np.sum((centred @ Q) ** 2) / max(np.sum(centred**2), 1e-12)))
        per["distance"].append(float(np.median(np.linalg.norm(T - T @ Q @ Q.T, axis=1))))
        per["norm"].append(float(np.median(np.linalg.norm(T, axis=1))))
    return {x: stats.interval(v) for x, v in per.items()} if per["norm"] else {}


def below_user(chains: dict[int, dict], scratch: dict[int, dict], orders: list[tuple]) -> dict:
    """Per order, the share of tasks 11-30 whose Start is below θ_u's (scratch's Start on the same task: scratch
    starts every task at θ_u), as a 95% t-interval over the orders both ran."""
    shares = []
    for s in sorted(set(chains) & set(scratch)):
        late = orders[s][LATE_FROM:] if len(orders[s]) > LATE_FROM else orders[s]
        tasks = [t for t in late if t in chains[s] and t in scratch[s]]
        if tasks:
            shares.append(float(np.mean([chains[s][t]["start"] < scratch[s][t]["start"] for t in tasks])))
    return stats.interval(shares) if shares else {}


def base_learner_target(scratch: dict) -> dict:
    """Deliverable 1: the scratch row solves >= 90% of the tasks and >= 75% of each kind's (means over orders)."""
    out = {"scratch share solved": (scratch["solved"]["mean"], ">=", 0.9)}
    for kind, figures in scratch["by_kind"].items():
        out[f"scratch share solved, {kind}"] = (figures["solved"]["mean"], ">=", 0.75)
    return {name: {"value": float(v), "threshold": t, "op": op, "holds": bool(v >= t)}
            for name, (v, op, t) in out.items()}  # fmt: skip
