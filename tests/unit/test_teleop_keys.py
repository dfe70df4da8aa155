"""Teleop's pure parts: key mapping (teleop_twist_keyboard), and demonstration recording."""

from __future__ import annotations

import numpy as np
import pytest

from schemas.messages import Observation, Point2D, Pose2D, StepResult, Twist, Vector3
from services.teleop.demonstration_recorder import DemonstrationRecorder
from services.teleop.keys import TeleopState, apply_key, nearest_discrete_action


@pytest.mark.parametrize(
    "key,linear,angular",
    [
        ("i", 0.5, 0.0),
        (",", -0.5, 0.0),
        ("j", 0.0, 1.0),
        ("l", 0.0, -1.0),
        ("u", 0.5, 1.0),
        ("o", 0.5, -1.0),
        ("m", -0.5, -1.0),
        (".", -0.5, 1.0),
        ("k", 0.0, 0.0),
        (" ", 0.0, 0.0),
    ],
)
def test_move_keys(key, linear, angular):
    t = apply_key(TeleopState(), key).twist()
    assert (t.linear.x, t.angular.z) == (linear, angular)
    assert t.linear.y == t.linear.z == t.angular.x == t.angular.y == 0.0


def test_speed_keys_scale_and_keep_direction():
    s = apply_key(TeleopState(), "i")
    s = apply_key(s, "q")
    assert s.twist().linear.x == pytest.approx(0.55) and s.turn == pytest.approx(1.1)
    s = apply_key(s, "x")
    assert s.speed == pytest.approx(0.495) and s.turn == pytest.approx(1.1)
    s = apply_key(s, "c")
    assert s.turn == pytest.approx(0.99) and s.x == 1  # still driving forward
    for _ in range(30):
        s = apply_key(s, "w")
    assert s.speed == 1.5  # capped at the paper's clip
    assert apply_key(s, "?").twist() == Twist()  # any other key stops


def test_nearest_discrete_action():
    assert nearest_discrete_action(0.5, 0.0) == 0
    assert nearest_discrete_action(0.1, 1.0) == 1 and nearest_discrete_action(0.0, -1.0) == 2
    assert nearest_discrete_action(0.0, 0.0) == -1 and nearest_discrete_action(-0.5, 0.0) == -1


def _result(episode, d, omega, success=False):
    obs = Observation(
        d=d,
        omega_deg=omega,
        beta_deg=10.0,
        zeta_deg=20.0,
        d_bin=int(d + 0.5),
        omega_bin=1,
        beta_bin=1,
        zeta_bin=2,
        pose=Pose2D(x=0, y=0),
        target=Point2D(x=1, y=1),
    )
    return StepResult(
        episode=episode,
        step=1,
        observation=obs,
        reward=-0.1,
        terminated=success,
        truncated=False,
        success=success,
        task_index=2,
    )


def test_recorder_pairs_states_with_twists_and_splits_episodes():
    rec = DemonstrationRecorder("tb0")
    go, turn, stop = Twist(linear=Vector3(x=0.5)), Twist(angular=Vector3(z=1.0)), Twist()
    rec.add(None, go)  # nothing seen yet: dropped
    rec.add(_result(0, 2.0, 30.0), turn)
    rec.add(_result(0, 1.8, 5.0), go)
    rec.add(_result(0, 1.7, 5.0), stop)  # idle tick: not a choice
    rec.add(_result(1, 3.0, -40.0), Twist(angular=Vector3(z=-1.0)))
    demos = rec.finish()
    assert len(demos) == 2 and demos[0].task_index == 2
    assert demos[0].action_indices.tolist() == [1, 0]
    assert np.allclose(demos[0].states, [[2.0, 30.0], [1.8, 5.0]])
    assert demos[1].action_indices.tolist() == [2]


def test_the_status_line_shows_scales_what_is_sent_who_drives_and_the_robot():
    from services.teleop.screen import banner, status_line

    state = apply_key(apply_key(TeleopState(), "q"), "u")
    assert status_line(state, None).endswith("no state from the environment yet")
    obs = Observation(
        d=1.234, omega_deg=-12.0, beta_deg=0.0, zeta_deg=0.0, d_bin=2, omega_bin=29, beta_bin=0, zeta_bin=0,
        pose=Pose2D(x=1.0, y=-0.5, yaw=0.5), target=Point2D(x=2.0, y=0.0),
    )  # fmt: skip
    result = StepResult(
        episode=12, step=40, observation=obs, reward=-0.2, terminated=False, truncated=False, success=False,
        task_index=3, controlled_by="teleop",
    )  # fmt: skip
    line = status_line(state, result)
    assert line.startswith("scale 0.55 m/s 1.10 rad/s | sending +0.55 m/s +1.10 rad/s | teleop drives")
    assert "task 3 ep 12 step 40" in line and "d 1.23 m ω -12°" in line and "pose (+1.00, -0.50, +29°)" in line
    assert "driving tb4" in banner("tb4") and "<robot>" not in banner("tb4") and "`" not in banner("tb4")
    for width in (100, 80, 60, 40, 20):  # a narrower terminal drops the least needed parts, never wraps
        narrow = status_line(state, result, width)
        assert len(narrow) <= width and narrow.startswith(("sending +0.55 m/s", "scale")), (width, narrow)
    assert status_line(state, result, 80) == "sending +0.55 m/s +1.10 rad/s | teleop drives | d 1.23 m ω -12°"
    assert "task 3" in status_line(state, result, 100) and "pose" not in status_line(state, result, 100)
    assert status_line(state, result, 20) == "sending +0.55 m/s +1"  # the one part left, cut
    unseen = obs.model_copy(update={"target_visible": False, "odom_linear": 0.3})
    lost = result.model_copy(update={"observation": unseen})
    assert "d 1.23 m ω -12° (target out of sight)" in status_line(state, lost, 100)
    assert status_line(state, lost, 300).endswith("odom +0.30 m/s +0.00 rad/s")
