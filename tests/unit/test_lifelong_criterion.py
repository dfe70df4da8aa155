"""The criterion study's figures (sarl/experiments/lifelong_criterion.py) on made-up chains whose answers are
known: share solved and median trajectories censored at the cap, overall and by kind, and the targets'
verdicts over tasks 11-30."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sarl.experiments import lifelong_criterion as lc

# rescue tasks of the study by kind (lifelong_criterion.kinds): 6, 13 b-/right; 7, 8 b+/right; 11 b+/left
KINDS = {6: "b-/right", 13: "b-/right", 7: "b+/right", 8: "b+/right", 11: "b+/left"}


def _figures(solved: bool, n: int, start: float = 0.0, tune: float = 1.0, final: float | None = None) -> dict:
    final = tune if final is None else final
    return {"solved": solved, "trajectories": n, "check_episodes": 10, "start": start, "tune": tune,
            "final": final, "update": tune, "auc": (start + tune) / 2}  # fmt: skip


def test_kinds_are_the_offsets_sign_and_the_worn_side():
    assert lc.kinds(list(KINDS)) == KINDS


def test_share_solved_and_censored_median_overall_and_by_kind():
    order = (6, 7, 8, 11, 13)
    chain = {
        6: _figures(False, 300),
        7: _figures(True, 0),
        8: _figures(True, 20),
        11: _figures(True, 40),
        13: _figures(False, 120),
    }  # fmt: skip (13: not solved at 120 of a cap of 300: censored there)
    s = lc.summary({0: chain, 1: chain}, [order, order], cap=300)
    assert s["solved"]["mean"] == pytest.approx(0.6)
    assert s["trajectories"]["mean"] == 40  # median of 300, 0, 20, 40, 300
    assert s["check_episodes"]["mean"] == 50
    assert s["by_kind"]["b-/right"]["solved"]["mean"] == 0.0 and s["by_kind"]["b-/right"]["trajectories"]["mean"] == 300
    assert s["by_kind"]["b+/right"]["solved"]["mean"] == 1.0 and s["by_kind"]["b+/right"]["tasks"] == 2
    assert "b-/left" not in s["by_kind"]


def test_every_figure_is_given_by_kind_and_the_report_has_a_table_per_kind():
    from sarl.experiments.lifelong_family_report import _by_kind_tables

    order = (6, 7, 8, 13)
    chain = {6: _figures(False, 300, 0.0, 0.4, final=0.2), 7: _figures(True, 0, 1.0, 1.0),
             8: _figures(True, 20, 0.5, 1.0, final=0.9), 13: _figures(True, 60, 0.0, 0.9, final=0.6)}  # fmt: skip
    s = lc.summary({0: chain, 1: chain}, [order, order], cap=300)
    b_right = s["by_kind"]["b-/right"]
    assert b_right["final"]["mean"] == pytest.approx(0.4) and b_right["auc"]["mean"] == pytest.approx(0.325)
    assert s["by_kind"]["b+/right"]["start"]["mean"] == pytest.approx(0.75)
    lines = _by_kind_tables({"criterion": {"pg-ella/cma-es": s}}, sorted(s["by_kind"]))
    assert "### b-/right (2 tasks of each order)" in lines
    # solved 50%, median trajectories of 300 (censored) and 60, Start 0, Tune 65, Final 40, AUC 32.5
    assert "| pg-ella/cma-es | 50.0 ± 0.0 | 180.0 ± 0.0 | 0.0 ± 0.0 | 65.0 ± 0.0 | 40.0 ± 0.0 | 32.5 ± 0.0 |" in lines


def test_the_targets_compare_the_best_lifelong_learner_with_scratch_paired_by_order():
    orders = [(6, 7, 8, 11, 13), (13, 11, 8, 7, 6)]
    scratch = {s: {t: _figures(True, 120, start=0.2) for t in o} for s, o in enumerate(orders)}
    fast = {s: {t: _figures(True, 30 + 2 * s, start=0.9) for t in o} for s, o in enumerate(orders)}
    chains = {"scratch/cma-es": scratch, "pg-ella/cma-es": fast,
              "single-best/cma-es": {s: {t: _figures(True, 100, start=0.5 + 0.1 * s) for t in o}
                                     for s, o in enumerate(orders)},
              "oracle": {s: {t: _figures(True, 0, start=1.0) for t in o} for s, o in enumerate(orders)}}  # fmt: skip
    t = lc.targets(chains, orders, "cma-es", cap=300)
    ratio = t["pg-ella/cma-es trajectories to criterion over scratch's (log-ratio)"]
    assert ratio["value"] == pytest.approx((math.log(30 / 120) + math.log(32 / 120)) / 2) and ratio["holds"]
    assert t["pg-ella/cma-es zero-shot Start over the oracle's"]["value"] == pytest.approx(0.9)
    assert t["pg-ella/cma-es Start minus single-best's"]["value"] == pytest.approx(0.35)
    assert t["pg-ella/cma-es share solved minus scratch's"]["holds"]
    slow = {s: {t: _figures(s == 0, 200) for t in o} for s, o in enumerate(orders)}
    t = lc.targets({**chains, "pg-ella/cma-es": slow}, orders, "cma-es", cap=300)
    assert not t["pg-ella/cma-es trajectories to criterion over scratch's (log-ratio)"]["holds"]
    assert not t["pg-ella/cma-es share solved minus scratch's, b-/right"]["holds"]
    # a study under way: the targets pair only the orders every compared method ran
    one_order = {**chains, "pg-ella/cma-es": {0: fast[0]}}
    t = lc.targets(one_order, orders, "cma-es", cap=300)
    assert t["pg-ella/cma-es Start minus single-best's"]["value"] == pytest.approx(0.4)
    base = lc.base_learner_target(lc.summary(scratch, orders, cap=300))
    assert all(x["holds"] for x in base.values()) and "scratch share solved, b+/left" in base


def test_agreement_is_the_cosine_of_two_orders_changes_from_theta_u_on_tasks_both_solved():
    from services.policies import user_theta

    u = user_theta("rich")
    change = np.zeros_like(u)
    change[1, 0] = 1.0  # the bias on v_ω
    other = np.zeros_like(u)
    other[0, 0] = 1.0

    def chain(seed: int, thetas: dict, solved: bool = True) -> dict:
        tasks = [{"task": t, "solved": solved, "theta": (u + th).tolist()} for t, th in thetas.items()]
        return {"job": {"method": "scratch", "base": "cma-es", "variant": "", "seed": seed}, "tasks": tasks}

    results = [chain(0, {6: change, 7: change}), chain(1, {6: 2 * change, 7: other}), chain(2, {6: -change}, False)]
    a = lc.agreement(results, "scratch/cma-es", "rich")
    assert a["pairs"] == 2 and a["mean"] == pytest.approx(0.5)  # task 6: 1.0; task 7: 0.0; order 2 unsolved


def test_the_interim_table_gives_a_criterion_chains_share_solved_and_trajectories():
    from sarl.experiments.interim import interim_figures

    def record(task: int, solved: bool, n: int) -> dict:
        e = {"success_rate": 1.0 if solved else 0.0}
        return {"task": task, "at": [0, 300], "curve": [e, e], "solved": solved, "trajectories": n,
                "check_episodes": 10}  # fmt: skip

    tasks = [record(6, True, 40), record(7, True, 0), record(8, False, 300)]
    final = [{"task": t["task"], "success_rate": t["curve"][-1]["success_rate"]} for t in tasks]
    result = {"job": {"method": "scratch", "base": "cma-es", "variant": "", "seed": 0}, "tasks": tasks, "final": final}
    f = interim_figures([result])["scratch/cma-es"]
    assert f["solved"] == pytest.approx(2 / 3) and f["trajectories"] == 40


def test_basis_fit_measures_the_folded_solutions_against_the_span_of_the_final_basis():
    """Only the solved tasks that trained count (the others never entered L); with L the first two axes of
    θ-space (d = 4), the third axis holds what span(L) misses."""
    trained = [([[1.0, 0.0], [0.5, 0.0]], 10), ([[0.0, 2.0], [0.0, 0.0]], 20), ([[1.0, 1.0], [1.0, 0.0]], 30)]
    tasks = [{"task": i, "theta": th, "solved": True, "trajectories": n} for i, (th, n) in enumerate(trained)]
    tasks += [{"task": 7, "theta": [[9.0, 9.0], [9.0, 9.0]], "solved": False, "trajectories": 300},
              {"task": 8, "theta": [[0.0, 0.0], [0.0, 9.0]], "solved": True, "trajectories": 0}]  # fmt: skip
    L = np.eye(4)[:, :2].tolist()
    result = {"job": {"method": "pg-ella", "base": "cma-es", "variant": ""}, "tasks": tasks, "basis": {"L": L}}
    ablation = {**result, "job": {**result["job"], "variant": " an ablation"}, "tasks": tasks[3:]}
    fit = lc.basis_fit([result, ablation], "pg-ella/cma-es")
    assert fit["variance_in_span"]["mean"] == pytest.approx(16 / 19)  # the centred third axis: 0.5 of 19/6
    assert fit["distance"]["mean"] == pytest.approx(0.5)  # distances 0.5, 0, 1
    assert fit["norm"]["mean"] == pytest.approx(math.sqrt(3))
    assert lc.basis_fit([result], "lpg-ftw/cma-es") == {}


def test_below_user_is_the_share_of_late_tasks_that_start_below_theta_u():
    order = tuple(range(20, 32))  # tasks 11-30 of an order of 12: its last two
    scratch = {0: {t: _figures(True, 0, start=0.5) for t in order}}
    chain = {0: {t: _figures(True, 0, start=0.5) for t in order}}
    chain[0][31]["start"], chain[0][20]["start"] = 0.2, 0.0  # (task 20 is among the first ten: not counted)
    assert lc.below_user(chain, scratch, [order])["mean"] == pytest.approx(0.5)
