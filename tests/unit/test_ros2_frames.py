"""The ROS 2 bridge's pure parts (services/ros2/names.py, frames.py), without rclpy: robot ids as ROS 2
names, what a StepResult becomes, and what a ROS 2 Twist becomes."""

from __future__ import annotations

import math

import pytest

from schemas.messages import TaskSpec, TerrainPatch
from services.ros2.frames import BridgeFrames, command
from services.ros2.names import RosNameError, namespaces, parse_mapping
from tests.helpers import step_result


def test_robot_ids_that_ros2_rejects_are_refused_naming_the_rule_unless_mapped():
    assert namespaces(("tb0", "robot_2")) == {"tb0": "tb0", "robot_2": "robot_2"}
    for bad in ("tb-1", "1tb"):
        with pytest.raises(RosNameError, match=f"robot id '{bad}' is not a ROS 2 name \\(letters, digits and '_'"):
            namespaces((bad,))
    assert namespaces(("tb-1",), parse_mapping(("tb-1=tb_1",))) == {"tb-1": "tb_1"}
    with pytest.raises(RosNameError, match="the namespace 'a-b' given to robot 'tb0'"):
        namespaces(("tb0",), {"tb0": "a-b"})
    with pytest.raises(RosNameError, match="share the ROS 2 namespace 'tb0'"):
        namespaces(("tb0", "tb-0"), {"tb-0": "tb0"})
    with pytest.raises(RosNameError, match="does not serve: tb9"):
        namespaces(("tb0",), {"tb9": "x"})
    with pytest.raises(RosNameError, match="ROBOT=NAME"):
        parse_mapping(("tb0",))


def test_a_twist_is_clipped_as_every_command_and_a_non_finite_one_refused_naming_its_field():
    twist = command((3.0, 0.7, 0.0), (0.2, 0.0, -2.0))  # a diff drive takes linear.x and angular.z only
    assert (twist.linear.x, twist.linear.y, twist.angular.z, twist.angular.x) == (1.5, 0.0, -1.5, 0.0)
    assert command((0.3, 0.0, 0.0), (0.0, 0.0, 0.25)).angular.z == 0.25
    for linear, angular, field in (
        ((math.nan, 0, 0), (0, 0, 0), "linear.x"),
        ((0, 0, 0), (math.inf, 0, 0), "angular.x"),
    ):
        with pytest.raises(ValueError, match=field):
            command(linear, angular)


def test_a_step_becomes_the_recordings_topics_but_cmd_vel_and_tf_with_pose_and_the_clock():
    frames = BridgeFrames("tb_1", control_hz=10, clock=True)
    patch = TerrainPatch(x_min=0, y_min=0, x_max=1, y_max=1, mu1=0.5, mu2=0.5)
    frames.on_world(TaskSpec(index=3, name="t", mu1=1.0, mu2=1.0, patches=(patch,)))
    first, second = frames.on_step(step_result(0, 1.0)), frames.on_step(step_result(1, 1.25))
    topics = [m.topic for m in second]
    assert "/tb_1/cmd_vel" not in topics and "/tf" not in topics  # taken in, not sent out; no tf2_msgs wheel
    assert {"/tb_1/odom", "/tb_1/pose", "/tb_1/reward", "/clock"} <= set(topics)
    markers = next(m for m in first if m.topic == "/tb_1/markers")  # at the episode's start, with the patch
    assert [mk["ns"] for mk in markers.message["markers"]] == ["arena", "target", "patches"]
    odom, pose = (next(m for m in second if m.topic == t) for t in ("/tb_1/odom", "/tb_1/pose"))
    assert pose.message["pose"] == odom.message["pose"]["pose"] and pose.message["pose"]["position"]["x"] == 1.25
    assert pose.message["header"] == odom.message["header"] and odom.message["header"]["frame_id"] == "tb_1/odom"
    clock = next(m for m in second if m.topic == "/clock")
    assert clock.message["clock"] == {"sec": 0, "nanosec": 100_000_000} == odom.message["header"]["stamp"]
    assert "/clock" not in [m.topic for m in BridgeFrames("tb0", 10).on_step(step_result(0, 0.0))]
