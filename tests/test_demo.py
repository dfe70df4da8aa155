"""The main job, shortened: the whole system runs a lifelong PG-ELLA curriculum and leaves its results."""

from __future__ import annotations

import csv

import pytest

from sarl.demo import run_demo
from services.learner.hub import LearnerHub
from tests.system import endpoint, free_port

pytestmark = pytest.mark.timeout(240)


def test_demo_writes_metrics_checkpoint_and_curve(tmp_path):
    out = run_demo(tmp_path, episodes=2, second_round=1, listen=(endpoint(free_port()),))
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    assert len(rows) == 2 * 2 + 3 * 2 + 5 * 1
    assert [int(r["episode"]) for r in rows] == list(range(15))
    assert {int(r["task_index"]) for r in rows} == {1, 2, 3, 4, 5}
    assert (out / "learning_curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    hub = LearnerHub.restore(out / "checkpoint")
    assert hub.active_name == "pg-ella" and hub.consumed == 15
    assert "lost 0" in (out / "summary.txt").read_text()
