"""Teleop taking the robot over from the agent, as twist_mux does in ROS: the arbitration rule (mux.py)
and the shared lockstep environment (takeover.py), in process with real pybullet."""

from __future__ import annotations

import math

import numpy as np
import pytest

from schemas.messages import Action, ResetRequest, Twist, Vector3
from services.environment.lockstep import ActionRefused
from services.environment.mux import TELEOP_HOLDS, Source, VelocityMux
from services.environment.takeover import SharedRobot


def test_the_highest_live_source_holds_and_teleop_hands_back_after_its_timeout():
    mux = VelocityMux()
    assert mux.holder(0.0) == "agent"  # nobody has spoken: the lowest priority drives
    mux.heard("teleop", 1.0)
    assert mux.holder(1.0) == "teleop" and mux.holder(1.5) == "teleop" and mux.holder(1.51) == "agent"
    three = VelocityMux((Source("joystick", 50, 1.0), Source("teleop", 100, 0.5), Source("agent", 10, math.inf)))
    three.heard("joystick", 0.0)
    three.heard("teleop", 0.2)
    assert [three.holder(t) for t in (0.3, 0.8, 1.1)] == ["teleop", "joystick", "agent"]
    with pytest.raises(ValueError, match="unknown velocity source 'ghost'"):
        three.heard("ghost", 0.0)


def _forward(speed: float = 0.3) -> Twist:
    return Twist(linear=Vector3(x=speed), angular=Vector3())


def test_teleop_cuts_the_agents_episode_drives_from_where_the_robot_stands_and_hands_back(env):
    shared = SharedRobot(env)
    start = env.reset(ResetRequest(robot="tb0", episode=7, seed=3))
    step1 = shared.action(Action(robot="tb0", episode=7, step=0, linear=0.2, angular=0.0))[0]
    pose = env.core.sim.pose()
    results = shared.command(_forward(), now=10.0)
    cut, drive = results
    assert (cut.episode, cut.step, cut.truncated, cut.truncation_reason) == (7, 2, True, "preempted")
    assert drive.episode == 8 and drive.controlled_by == "teleop" and drive.step == 0
    assert np.allclose((drive.observation.pose.x, drive.observation.pose.y), pose[:2], atol=1e-3)  # it stays put
    assert shared.reset_refusal() == TELEOP_HOLDS
    # the agent's in-flight action of the cut episode is told again; any other is refused
    assert shared.action(Action(robot="tb0", episode=7, step=1, linear=0.2, angular=0.0)) == [cut]
    with pytest.raises(ActionRefused, match="teleop holds"):
        shared.action(Action(robot="tb0", episode=8, step=0, linear=0.2, angular=0.0))
    moved = [shared.tick(10.0 + 0.1 * k)[0] for k in range(1, 5)]  # 0.1-0.4 s: the command holds
    assert all(r.controlled_by == "teleop" and r.applied_linear == pytest.approx(0.3) for r in moved)
    assert moved[-1].distance_driven > 0.05
    assert shared.tick(10.6) == [] and not shared.teleop_holds and shared.reset_refusal() is None  # dead-man
    again = env.reset(ResetRequest(robot="tb0", episode=9, seed=4))
    assert again.controlled_by == "agent" and start.episode == 7 and step1.step == 1
    assert shared.action(Action(robot="tb0", episode=9, step=0, linear=0.2, angular=0.0))[0].step == 1


def test_teleop_between_two_agent_episodes_cuts_nothing(env):
    shared = SharedRobot(env)
    env.reset(ResetRequest(robot="tb0", episode=1, seed=1, max_steps=1))
    shared.action(Action(robot="tb0", episode=1, step=0, linear=0.2, angular=0.0))  # the episode ends
    (drive,) = shared.command(_forward(), now=0.0)
    assert drive.controlled_by == "teleop" and drive.truncation_reason == ""
