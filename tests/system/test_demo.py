"""The main job, shortened: the whole system runs a lifelong PG-ELLA curriculum and leaves its results."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from sarl.demo import DemoPlan, run_demo
from sarl.demo_unseen import UNSEEN_TASK
from sarl.experiments.chains import family_task
from sarl.expert_basis import EXPERT_BASIS
from sarl.in_process import make_env
from services.agent.evaluation import evaluate, evaluation_seeds
from services.environment.config import EnvConfig
from services.learner.core import LearnerCore
from services.policies import THETA_USER, GaussianLinearPolicy, from_params
from services.recording.mcap_file import read_messages
from tests.helpers import endpoint, free_port, has_extra, rrd_rows

pytestmark = pytest.mark.timeout(240)


def test_demo_writes_metrics_checkpoint_curve_and_evaluated_summary(tmp_path, monkeypatch, capsys):
    """Two robots, every task evaluated at start and end on held-out starts; the summary has each task's
    start, end and θ_u figures, and only training episodes reached the learner. Then the unseen family
    task on a third robot, started from the expert basis and its descriptor: its start is the zero-shot
    policy of the restored basis (before any of its trajectories), and its mean-θ baseline ran on the
    agent's evaluation starts (θ_u in process on those seeds gives the agent's θ_u figures exactly)."""
    plan = DemoPlan(from_user=2, skid=2, others=2, evaluate=2, user_episodes=1, unseen_episodes=2)
    monkeypatch.chdir(tmp_path)  # results in runs/<timestamp>, as `make demo` has them
    out = tmp_path / run_demo(Path("runs"), plan, listen=(endpoint(free_port()),))
    printed = capsys.readouterr().out.splitlines()  # not a terminal: rich's 80 columns, and no line past them
    assert any(line.startswith("task robot") for line in printed) and max(map(len, printed)) <= 80, printed
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    training = [r for r in rows if not r["evaluation"]]
    assert len(training) == 6 * 2 and {int(r["task_index"]) for r in training} == {1, 2, 3, 4, 5, UNSEEN_TASK}
    assert {r["robot"] for r in rows} == {"tb0", "tb1", "tb2"}
    # tasks 1, 2, 3 start from π_u (start is θ_u's figure); tasks 4, 5 and the unseen one from a basis,
    # with θ_u beside
    assert len(rows) == len(training) + 3 * 2 * 2 + 3 * 3 * 2
    assert (out / "learning_curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    core = LearnerCore.restore(out / "checkpoint")
    assert core.active_name == "pg-ella" and core.consumed == 10
    assert core.instances["pg-ella"].config.base == "reinforce"
    summary = json.loads((out / "summary.json").read_text())
    assert sorted(summary["tasks"], key=int) == ["1", "2", "3", "4", "5", str(UNSEEN_TASK)]
    assert summary["tasks"]["3"]["starts_from"] == "π_u" and summary["tasks"]["4"]["starts_from"] == "PG-ELLA basis"
    for figures in summary["tasks"].values():
        assert figures["start"]["starts"] == figures["end"]["starts"] == figures["pi_u"]["starts"] == 2
    assert summary["every_task_ends_at_90"] == all(f["end"]["success"] >= 0.9 for f in summary["tasks"].values())
    assert "lost 0" in (out / "summary.txt").read_text()
    # run.mcap (the paper part) and run-unseen.mcap: every episode metrics.csv has, step for step
    ends = [json.loads(m.data) for name in ("run.mcap", "run-unseen.mcap")
            for topic, _, m, _ in read_messages(out / name) if topic.endswith("/events")]  # fmt: skip
    recorded = sorted((e["robot"], e["episode"], e["steps"]) for e in ends if e["event"] == "episode_end")
    assert recorded == sorted((r["robot"], int(r["episode"]), int(r["steps"])) for r in rows)
    if has_extra("rerun", "view"):  # run.rrd and run-unseen.rrd: a pose per StepResult
        drawn = rrd_rows(out / "run.rrd") + rrd_rows(out / "run-unseen.rrd")
        for robot in ("tb0", "tb1", "tb2"):
            steps = sum(int(r["steps"]) + 1 for r in rows if r["robot"] == robot)
            assert drawn[f"/{robot}/arena/robot"] == steps, (robot, drawn)

    unseen = summary["tasks"][str(UNSEEN_TASK)]
    assert unseen["robot"] == "tb2" and unseen["starts_from"] == "expert basis"
    assert unseen["mean_theta"]["starts"] == unseen["pi_u"]["starts"] == 2
    verdict = summary["unseen_task"]
    assert verdict["start_minus_pi_u"] == unseen["start"]["success"] - unseen["pi_u"]["success"]
    assert verdict["holds"] == (min(verdict["start_minus_pi_u"], verdict["start_minus_mean_theta"]) >= 0.3
                                and verdict["end"] >= 0.9)  # fmt: skip
    env = make_env(family_task(UNSEEN_TASK), EnvConfig(reward=plan.reward))
    try:
        pi_u = evaluate(env, GaussianLinearPolicy(THETA_USER), UNSEEN_TASK, evaluation_seeds(2))
        basis = LearnerCore.restore(EXPERT_BASIS).instances["pg-ella"]
        zero_shot = basis.zero_shot_params(UNSEEN_TASK, 0, family_task(UNSEEN_TASK).descriptor)
        start = evaluate(env, from_params(zero_shot).deterministic(), UNSEEN_TASK, evaluation_seeds(2))
    finally:
        env.core.close()
    assert (pi_u.success_rate, pi_u.mean_return) == (unseen["pi_u"]["success"], unseen["pi_u"]["return"])
    assert (start.success_rate, start.mean_return) == (unseen["start"]["success"], unseen["start"]["return"])
    assert UNSEEN_TASK not in basis.model.tasks and len(basis.model.tasks) == 40


def test_demo_records_what_its_agents_sent_and_sarl_replay_runs_an_episode_again(tmp_path):
    """The agents' recordings hold every trajectory the learner took; `sarl replay` finds an episode,
    runs it again from its recorded start exactly (the replayed states are the recorded ones) and writes
    the top-down PNG and the GIF; a missing episode is a one-line error."""
    import subprocess
    import sys

    from PIL import Image

    from sarl.replay import find_episode, rerun
    from services.agent.trajectory_recorder import read_records, record_path

    plan = DemoPlan(from_user=1, skid=1, others=1, evaluate=1, user_episodes=1, unseen_episodes=0)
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
