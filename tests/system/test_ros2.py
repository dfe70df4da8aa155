"""sarl on ROS 2 (docs/ros2.md), with a real ROS 2 (the ros2 extra) in processes of its own: a plain rclpy
node sees every step of a robot that `sarl up --ros2` runs, and a node publishing Twist drives it. Each test
runs on a ROS_DOMAIN_ID of its own, with discovery on this host only, so that the suite's workers do not
hear each other."""

from __future__ import annotations

import io
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from deploy.supervisor import Supervisor
from schemas import keys
from schemas.messages import StepResult
from tests.helpers import Collector, Lines, endpoint, free_port, require_extra, spawn, stop

require_extra("rclpy", "ros2")

NODES = Path(__file__).parents[1] / "ros2_nodes"


def ros_env(port: int) -> dict[str, str]:
    """A ROS 2 domain of this test's own (from its zenoh port, which no other running test holds), found on
    this host only."""
    return {**os.environ, "ROS_DOMAIN_ID": str(1 + port % 200), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}


def _curriculum(tmp_path: Path, episodes: int) -> Path:
    path = tmp_path / "curriculum.json"
    stage = {"tasks": [1], "episodes_per_task": episodes, "policy": "user"}
    path.write_text(json.dumps({"stages": [stage], "default_algorithm": "reinforce"}))
    return path


def _system(port: int, **kwargs) -> tuple[Supervisor, io.StringIO]:
    log = io.StringIO()
    sup = Supervisor(listen=(endpoint(port),), out=log, env=ros_env(port), enable=("ros2_bridge",),
                     extra_args={"ros2_bridge/tb0": ["--clock"]}, **kwargs)  # fmt: skip
    return sup, log


def test_a_ros2_node_sees_every_step_of_a_sarl_robot_with_either_qos(tmp_path):
    """`sarl up --ros2`: an rclpy node subscribed to /tb0/odom with the default QoS hears every StepResult's
    pose, equal within float precision and in order; one with `qos_profile_sensor_data` hears them too."""
    port = free_port()
    sup, log = _system(port, skip=("agent",))
    listener = subprocess.Popen([sys.executable, str(NODES / "odom_listener.py"), "/tb0/odom", str(tmp_path / "heard.json")],
                                env=ros_env(port), stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)  # fmt: skip
    seen: list = []
    try:
        sup.start(on_router=lambda router: seen.append(Collector(router, keys.env_state("tb0"), StepResult)))
        lines = Lines(listener)
        assert lines.wait("ready", timeout=60), log.getvalue() + lines.text
        agent = spawn(["agent", "--robot", "tb0", "--curriculum",
                       str(_curriculum(tmp_path, 3)), "--sync"], port)  # fmt: skip
        assert agent.wait(timeout=120) == 0, stop(agent)[1]
        results = seen[0]
        listener.stdin.write(f"{len(results.items)}\n")
        listener.stdin.flush()
        assert listener.wait(timeout=30) == 0
    finally:
        if listener.poll() is None:
            listener.kill()
        sup.stop()
    heard = json.loads((tmp_path / "heard.json").read_text())
    steps = results.items
    assert len(steps) > 30 and len(heard["default"]) == len(steps), (len(heard["default"]), len(steps))
    for (_, _, x, y, qz, qw), s in zip(heard["default"], steps, strict=True):
        pose = s.observation.pose
        assert (x, y) == pytest.approx((pose.x, pose.y), abs=1e-12)
        assert 2 * math.atan2(qz, qw) == pytest.approx(pose.yaw, abs=1e-9)
    assert len(heard["sensor_data"]) >= 0.9 * len(steps)  # best effort: received, and nearly all of them
    stamps = [sec * 10**9 + ns for sec, ns, *_ in heard["default"]]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)  # the robot's clock only grows
