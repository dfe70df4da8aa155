"""The main job, shortened: the whole system runs a lifelong PG-ELLA curriculum and leaves its results."""

from __future__ import annotations

import csv
import json

import pytest

from sarl.demo import DemoPlan, run_demo
from services.learner.core import LearnerCore
from tests.helpers import endpoint, free_port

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
    core = LearnerCore.restore(out / "checkpoint")
    assert core.active_name == "pg-ella" and core.consumed == 10
    assert core.instances["pg-ella"].config.base == "reinforce"
    summary = json.loads((out / "summary.json").read_text())
    assert sorted(summary["tasks"]) == ["1", "2", "3", "4", "5"]
    assert summary["tasks"]["3"]["starts_from"] == "π_u" and summary["tasks"]["4"]["starts_from"] == "PG-ELLA basis"
    for figures in summary["tasks"].values():
        assert figures["start"]["starts"] == figures["end"]["starts"] == figures["pi_u"]["starts"] == 2
    assert summary["every_task_ends_at_90"] == all(f["end"]["success"] >= 0.9 for f in summary["tasks"].values())
    assert "lost 0" in (out / "summary.txt").read_text()


def test_demo_records_what_its_agents_sent_and_sarl_replay_runs_an_episode_again(tmp_path):
    """The agents' recordings hold every trajectory the learner took; `sarl replay` finds an episode,
    runs it again from its recorded start exactly (the replayed states are the recorded ones) and writes
    the top-down PNG and the GIF; a missing episode is a one-line error."""
    import subprocess
    import sys

    from PIL import Image

    from sarl.replay import find_episode, rerun
    from services.agent.trajectory_recorder import read_records, record_path

    plan = DemoPlan(from_user=1, skid=1, others=1, evaluate=1, user_episodes=1)
    out = run_demo(tmp_path, plan, listen=(endpoint(free_port()),))
    records = {robot: list(read_records(record_path(out / "trajectories", robot))) for robot in ("tb0", "tb1")}
    assert sum(len(r) for r in records.values()) == 5
    for robot, items in records.items():
        assert all(t.robot == robot and spec.index == t.task_index for t, spec, _ in items)
    traj, spec, seed = records["tb0"][-1]
    again = rerun(traj, spec, seed)
    assert again.max_state_error == (0.0, 0.0)
    assert find_episode(out, traj.episode, "tb0")[0].seq == traj.seq

    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "sarl.cli",
            "replay",
            str(out),
            "--episode",
            str(traj.episode),
            "--robot",
            "tb0",
            "--frames",
            "8",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    png, gif = out / "replay" / f"episode-{traj.episode}.png", out / "replay" / f"episode-{traj.episode}.gif"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert Image.open(gif).n_frames == 8
    missing = subprocess.run(
        [sys.executable, "-m", "sarl.cli", "replay", str(out), "--episode", "9999"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert missing.returncode == 2 and len(missing.stderr.strip().splitlines()) == 1
    assert "no recorded episode 9999" in missing.stderr
    nothing = subprocess.run(
        [sys.executable, "-m", "sarl.cli", "replay", str(tmp_path / "empty"), "--episode", "0"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert nothing.returncode == 2 and "Traceback" not in nothing.stderr
