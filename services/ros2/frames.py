"""What the bridge publishes into ROS 2 for one robot, and what it takes back, without rclpy or zenoh
(docs/ros2.md, "Topics").

Out, per robot R (its ROS 2 namespace), from each StepResult in order, the topics and frames of a sarl
recording (services/recording/ros2_frames.py): `/R/odom`, `/R/markers`, `/R/reward`, `/R/events`, and
`/R/pose` (geometry_msgs/PoseStamped, the odometry's pose and header). Two of a recording's topics stay
out: `/R/cmd_vel`, which the bridge takes in (publishing it would drive the robot with its own
commands), and `/tf`, since no tf2_msgs wheel exists. The bridge that owns the clock adds `/clock`
(rosgraph_msgs/Clock) at every StepResult: the robot's simulation clock, which runs on across episodes.

In: a `/R/cmd_vel` Twist becomes sarl's teleop command for the robot (linear.x, angular.z), clipped to
±1.5 as the environment clips every command; one with a value that is not finite is refused.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from schemas.messages import StepResult, TaskSpec, Twist, Vector3
from services.environment.robot import clip_command
from services.recording.ros2_frames import RobotFrames, RosMessage, stamp

#: The recording's topics the bridge leaves out (module docstring), by their name under the namespace.
LEFT_OUT = ("cmd_vel",)
LEFT_OUT_GLOBAL = ("/tf",)


@dataclass
class BridgeFrames:
    """One robot's StepResults, in order, as the bridge's RosMessages. `namespace`: its ROS 2 namespace;
    `clock`: whether this bridge publishes /clock."""

    namespace: str
    control_hz: int
    clock: bool = False
    task: TaskSpec | None = None  # the task in force (its patches and obstacles on the markers)
    frames: RobotFrames = field(init=False)

    def __post_init__(self) -> None:
        self.frames = RobotFrames(self.namespace, self.control_hz)

    def on_world(self, task: TaskSpec) -> None:
        self.task = task

    def on_step(self, result: StepResult) -> list[RosMessage]:
        left_out = {f"/{self.namespace}/{name}" for name in LEFT_OUT} | set(LEFT_OUT_GLOBAL)
        out = [m for m in self.frames.frames(result, self.task) if m.topic not in left_out]
        odom = next(m for m in out if m.datatype == "nav_msgs/msg/Odometry")
        pose = {"header": odom.message["header"], "pose": odom.message["pose"]["pose"]}
        out.append(RosMessage(f"/{self.namespace}/pose", "geometry_msgs/msg/PoseStamped", pose, odom.stamp_ns))
        if self.clock:
            out.append(RosMessage("/clock", "rosgraph_msgs/msg/Clock", {"clock": stamp(odom.stamp_ns)}, odom.stamp_ns))
        return out


def command(linear: tuple[float, float, float], angular: tuple[float, float, float]) -> Twist:
    """A ROS 2 Twist's (linear, angular) vectors as sarl's teleop Twist. ValueError naming the field when a
    value is not finite (the message is then dropped and counted, never applied)."""
    for name, vector in (("linear", linear), ("angular", angular)):
        for axis, value in zip("xyz", vector, strict=True):
            if not math.isfinite(value):
                raise ValueError(f"{name}.{axis} is {value!r}, not finite")
    v, w = clip_command(linear[0], angular[2])
    return Twist(linear=Vector3(x=v), angular=Vector3(z=w))
