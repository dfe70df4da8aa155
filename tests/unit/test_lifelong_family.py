"""The family study's analysis without a simulator run: its figures from chain records, the forward
transfer, the targets' verdicts, a family report that is missing or from other draws named, and the task
orders of a shorter study."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sarl.experiments import lifelong_family as lf
from sarl.experiments.chains import family_task
from sarl.experiments.runner import ExperimentError, Profile


def _record(task: int, curve: list[float], update: float | None = None) -> dict:
    r = {"task": task, "at": [0, 10, 20], "curve": [{"success_rate": y} for y in curve]}
    return r if update is None else {**r, "update": {"success_rate": update}}


def test_a_chains_figures_are_start_tune_update_final_and_the_trapezoid_auc():
    result = {"tasks": [_record(6, [0.0, 0.5, 1.0], update=0.75), _record(7, [0.2, 0.2, 0.4])],
              "final": [{"task": 6, "success_rate": 0.5}, {"task": 7, "success_rate": 0.4}]}  # fmt: skip
    f = lf.task_figures(result)
    assert f[6] == {"start": 0.0, "tune": 1.0, "update": 0.75, "final": 0.5, "auc": 0.5}
    assert f[7]["update"] == 0.4 and f[7]["auc"] == pytest.approx((0.2 + 0.2 + 0.2 + 0.4) / 4)


def test_forward_transfer_is_normalized_against_scratch_and_leaves_out_tasks_scratch_solves():
    chains = {0: {6: {"auc": 0.75}, 7: {"auc": 1.0}}, 1: {6: {"auc": 0.5}, 7: {"auc": 0.2}}}
    scratch = {0: {6: {"auc": 0.5}, 7: {"auc": 1.0}}, 1: {6: {"auc": 0.5}, 7: {"auc": 0.6}}}
    ft = lf._forward_transfer(chains, scratch, [(6, 7), (7, 6)])
    # seed 0: task 6 only, (0.75 - 0.5) / 0.5; seed 1: the mean of 0 and (0.2 - 0.6) / 0.4
    assert ft["undefined"] == 1 and ft["n"] == 2
    assert ft["mean"] == pytest.approx(np.mean([0.5, np.mean([0.0, -1.0])]))


def _interval(mean, low=None):
    low = mean - 0.01 if low is None else low
    return {"mean": mean, "half": mean - low, "low": low, "high": 2 * mean - low, "n": 5,
            "excludes_zero": low > 0 or 2 * mean - low < 0}  # fmt: skip


def test_the_targets_say_what_holds():
    base = "reinforce"
    summary = {x: {"start": _interval(0.5), "tune": _interval(0.6), "final": _interval(0.59), "auc": _interval(0.55)}
               for x in (f"lpg-ftw/{base}", f"pg-ella/{base}")}  # fmt: skip
    summary["oracle"] = {"start": _interval(0.9)}
    comparisons = {f"lpg-ftw/{base} - {n}/{base}": {"start": _interval(0.2), "auc": _interval(0.05, low=-0.02)}
                   for n in lf.NAIVE}  # fmt: skip
    comparisons[f"lpg-ftw/{base} - regression/{base}"] = {"start": _interval(0.03)}
    comparisons[f"lpg-ftw/{base} - pg-ella/{base}"] = {"tune": _interval(-0.01)}
    t = lf.targets({"settings": {"bases": [base]}, "summary": summary, "comparisons": comparisons})
    assert t["lpg-ftw/reinforce minus mean at start"]["holds"]
    assert not t["lpg-ftw/reinforce minus mean at auc"]["holds"]  # 5 points, short of 10
    assert not t["lpg-ftw/reinforce minus mean at auc, interval low"]["holds"]  # the interval holds zero
    assert t["lpg-ftw start over the oracle's"]["value"] == pytest.approx(0.5 / 0.9)
    assert not t["lpg-ftw start over the oracle's"]["holds"]
    assert t["lpg-ftw start minus the regression's"]["holds"]
    assert t["lpg-ftw/reinforce |final - tune|"]["holds"] and not t["lpg-ftw tune minus pg-ella's"]["holds"]


def test_a_family_report_that_is_missing_or_from_other_draws_is_named(tmp_path):
    with pytest.raises(ExperimentError, match=r"nothing\.json, which is missing"):
        lf.family_report(tmp_path / "nothing.json")
    spec = family_task(6)
    report = {"tasks": [{"task": 6, "descriptor": list(spec.descriptor), "theta": [[0.0] * 10] * 2}],
              "best_single_theta": [[0.1] * 10] * 2}  # fmt: skip
    path = tmp_path / "results.json"
    path.write_text(json.dumps(report))
    stars, best = lf.family_report(path)
    assert set(stars) == {6} and np.array(best).shape == (2, 10)
    report["tasks"][0]["descriptor"][6] += 0.1  # the bearing offset of another draw
    path.write_text(json.dumps(report))
    with pytest.raises(ExperimentError, match="task 6 was tuned on another draw"):
        lf.family_report(path)
    # a report that keeps the task itself: a change the descriptor does not show (the arrival test) is seen
    report["tasks"][0]["descriptor"] = list(spec.descriptor)
    report["tasks"][0]["spec"] = spec.model_dump(mode="json")
    path.write_text(json.dumps(report))
    assert set(lf.family_report(path)[0]) == {6}
    report["tasks"][0]["spec"]["arrival_turn_rate"] = None  # a draw before the family asked for it
    path.write_text(json.dumps(report))
    with pytest.raises(ExperimentError, match="task 6 was tuned on another draw"):
        lf.family_report(path)


def test_a_shorter_study_is_the_full_studys_first_tasks():
    """`--tasks N`: each seed's order of all the study's tasks, cut after N (not N tasks drawn anew), so a
    5-task run's chains are the beginning of the full study's, as in the friction study; the oracle's one
    chain covers every task the orders meet."""
    full, short = lf.task_orders(Profile(5)), lf.task_orders(Profile(5, tasks=5))
    assert len(full[0]) == 30 and [len(o) for o in short] == [5] * 5
    assert [o[:5] for o in full] == short
    assert len({o[0] for o in short}) > 1  # the orders differ
    assert lf.task_orders(Profile(2, quick=True)) == lf.task_orders(Profile(2, quick=True, tasks=3))
    oracle = lf.jobs(Profile(5, tasks=5))[0]  # evaluated, not trained: one chain over every task met
    assert oracle.method == "oracle" and set(oracle.tasks) == {t for o in short for t in o}
    assert lf.jobs(Profile(5))[0].tasks == full[0]  # the full study's oracle chain, as it ran


def test_a_reduced_run_says_so_in_its_report():
    from sarl.experiments.lifelong_family_report import _reduced

    assert "Reduced" in _reduced({"profile": {"seeds": 3, "quick": False}, "tasks": list(range(20))})[0]
    assert _reduced({"profile": {"seeds": 5, "quick": False}, "tasks": list(range(30))}) == []
    assert _reduced({"profile": {"seeds": 2, "quick": True}, "tasks": [1, 2, 3]}) == []  # (the quick profile's own)
