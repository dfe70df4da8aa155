"""The main job, shortened: the whole system runs a lifelong PG-ELLA curriculum and leaves its results."""

from __future__ import annotations

import csv
import json

import pytest

from sarl.demo import DemoPlan, run_demo
from services.learner.hub import LearnerHub
from tests.system import endpoint, free_port

pytestmark = pytest.mark.timeout(240)


def test_demo_writes_metrics_checkpoint_curve_and_evaluated_summary(tmp_path):
    """Two robots, every task evaluated at start and end on held-out starts; the summary has each task's
    start, end and θ_u figures, and only training episodes reached the learner."""
    plan = DemoPlan(from_user=2, skid=2, others=2, evaluate=2, user_episodes=1)
    out = run_demo(tmp_path, plan, listen=(endpoint(free_port()),))
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    training = [r for r in rows if not r["evaluation"]]
    assert len(training) == 5 * 2 and {int(r["task_index"]) for r in training} == {1, 2, 3, 4, 5}
    assert {r["robot"] for r in rows} == {"tb0", "tb1"}
    # tasks 1, 2, 3 start from π_u (start is θ_u's figure); tasks 4, 5 from the basis, with θ_u beside
    assert len(rows) == len(training) + 3 * 2 * 2 + 2 * 3 * 2
    assert (out / "learning_curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    hub = LearnerHub.restore(out / "checkpoint")
    assert hub.active_name == "pg-ella" and hub.consumed == 10
    assert hub.instances["pg-ella"].config.base == "reinforce"
    summary = json.loads((out / "summary.json").read_text())
    assert sorted(summary["tasks"]) == ["1", "2", "3", "4", "5"]
    assert summary["tasks"]["3"]["starts_from"] == "π_u" and summary["tasks"]["4"]["starts_from"] == "PG-ELLA basis"
    for figures in summary["tasks"].values():
        assert figures["start"]["starts"] == figures["end"]["starts"] == figures["pi_u"]["starts"] == 2
    assert summary["every_task_ends_at_90"] == all(f["end"]["success"] >= 0.9 for f in summary["tasks"].values())
    assert "lost 0" in (out / "summary.txt").read_text()
