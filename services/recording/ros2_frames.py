"""What a robot's StepResults become in a ROS 2 recording (docs/recordings.md): pure, no zenoh, no file.

Per robot `R`, topics named as a ROS 2 TurtleBot's under its namespace, stamped by the simulation clock:

| topic           | type                                  | when                                             |
|-----------------|---------------------------------------|--------------------------------------------------|
| `/R/cmd_vel`    | geometry_msgs/msg/Twist               | each control step: the velocity applied in it    |
| `/R/odom`       | nav_msgs/msg/Odometry                 | each StepResult: pose, odometry's velocities     |
| `/tf`           | tf2_msgs/msg/TFMessage                | each StepResult: `R/odom` -> `R/base_link`        |
| `/R/markers`    | visualization_msgs/msg/MarkerArray    | each episode start: arena, target, patches, boxes|
| `/R/reward`     | std_msgs/msg/Float64                  | each control step: its reward                    |
| `/R/events`     | std_msgs/msg/String (one JSON object) | episode start and end, who drives                |

The simulation clock of a robot runs on across episodes: an episode starts one control period after the
last one ended, so the stamps of a recording only grow. `R/odom` is the arena's frame (the pose is the
simulation's ground truth); the Odometry's twist is what wheel odometry reads, in the robot's frame.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

from schemas.messages import StepResult, TaskSpec
from services.environment.config import EnvConfig

NS = 1_000_000_000
PATCH_COLOURS = {"sand": (0.86, 0.72, 0.45), "carpet": (0.55, 0.25, 0.30), "custom": (0.5, 0.5, 0.5)}


@dataclass(frozen=True)
class RosMessage:
    """One message of the recording: its topic, ROS 2 type, fields (nested dicts) and stamp (ns)."""

    topic: str
    datatype: str
    message: dict
    stamp_ns: int


def stamp(ns: int) -> dict:
    return {"sec": ns // NS, "nanosec": ns % NS}


def header(ns: int, frame: str) -> dict:
    return {"stamp": stamp(ns), "frame_id": frame}


def quaternion(yaw: float) -> dict:
    """A rotation of `yaw` rad about z."""
    return {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2.0), "w": math.cos(yaw / 2.0)}


def twist(linear: float, angular: float) -> dict:
    return {"linear": {"x": linear, "y": 0.0, "z": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": angular}}


@dataclass
class RobotClock:
    """A robot's simulation clock across episodes, ns."""

    period_ns: int
    offset_ns: int = 0
    last_ns: int = -1  # the stamp of the last StepResult, -1 before the first

    def at(self, result: StepResult) -> int:
        if result.step == 0 and self.last_ns >= 0:  # a new episode: one control period after the last ended
            self.offset_ns = self.last_ns + self.period_ns
        self.last_ns = self.offset_ns + round(result.sim_time * NS)
        return self.last_ns


@dataclass
class RobotFrames:
    """Turns one robot's StepResults, in order, into RosMessages. `control_hz`: the environment's control
    rate (the step a cmd_vel is stamped at, and the gap between episodes)."""

    robot: str
    control_hz: int = EnvConfig().control_hz
    clock: RobotClock = field(init=False)
    episode_return: float = 0.0
    controller: str = ""

    def __post_init__(self) -> None:
        self.clock = RobotClock(NS // self.control_hz)

    def frames(self, result: StepResult, task: TaskSpec | None = None) -> list[RosMessage]:
        """The messages of one StepResult; `task`, the TaskSpec in force if known, draws the patches and
        obstacles on the episode's markers (without it the arena is the default square)."""
        r, t = self.robot, self.clock.at(result)
        obs, out = result.observation, []
        if result.step == 0:
            self.episode_return = 0.0
            out.append(self._event(t, "episode_start", result, task=result.task_index))
            out.append(RosMessage(f"/{r}/markers", "visualization_msgs/msg/MarkerArray",
                                  {"markers": markers(r, t, result, task)}, t))  # fmt: skip
        else:
            started = t - self.clock.period_ns  # a command acts over the control step before its result
            out.append(RosMessage(f"/{r}/cmd_vel", "geometry_msgs/msg/Twist",
                                  twist(result.applied_linear, result.applied_angular), started))  # fmt: skip
            out.append(RosMessage(f"/{r}/reward", "std_msgs/msg/Float64", {"data": result.reward}, t))
            self.episode_return += result.reward
        if result.controlled_by != self.controller:
            self.controller = result.controlled_by
            out.append(self._event(t, "controller", result, by=result.controlled_by))
        pose = {"position": {"x": obs.pose.x, "y": obs.pose.y, "z": 0.0}, "orientation": quaternion(obs.pose.yaw)}
        out.append(RosMessage(f"/{r}/odom", "nav_msgs/msg/Odometry", {
            "header": header(t, f"{r}/odom"), "child_frame_id": f"{r}/base_link",
            "pose": {"pose": pose, "covariance": [0.0] * 36},
            "twist": {"twist": twist(obs.odom_linear, obs.odom_angular), "covariance": [0.0] * 36},
        }, t))  # fmt: skip
        out.append(RosMessage("/tf", "tf2_msgs/msg/TFMessage", {"transforms": [{
            "header": header(t, f"{r}/odom"), "child_frame_id": f"{r}/base_link",
            "transform": {"translation": {"x": obs.pose.x, "y": obs.pose.y, "z": 0.0},
                          "rotation": quaternion(obs.pose.yaw)},
        }]}, t))  # fmt: skip
        if result.terminated or result.truncated:
            out.append(self._event(t, "episode_end", result, steps=result.step, success=result.success,
                                   terminated=result.terminated, truncation_reason=result.truncation_reason,
                                   episode_return=self.episode_return))  # fmt: skip
        return out

    def _event(self, t: int, name: str, result: StepResult, **fields: Any) -> RosMessage:
        text = json.dumps({"event": name, "robot": self.robot, "episode": result.episode, **fields})
        return RosMessage(f"/{self.robot}/events", "std_msgs/msg/String", {"data": text}, t)


def _marker(robot: str, t: int, ns: str, ident: int, kind: int, xyz: tuple, scale: tuple, rgba: tuple,
            yaw: float = 0.0, points: tuple = ()) -> dict:  # fmt: skip
    return {
        "header": header(t, f"{robot}/odom"), "ns": ns, "id": ident, "type": kind, "action": 0,
        "pose": {"position": dict(zip("xyz", xyz, strict=True)), "orientation": quaternion(yaw)},
        "scale": dict(zip("xyz", scale, strict=True)), "color": dict(zip("rgba", rgba, strict=True)),
        "lifetime": {"sec": 0, "nanosec": 0}, "frame_locked": False,
        "points": [dict(zip("xyz", p, strict=True)) for p in points], "colors": [], "texture_resource": "",
        "texture": {"header": header(0, ""), "format": "", "data": b""}, "uv_coordinates": [], "text": "",
        "mesh_resource": "", "mesh_file": {"filename": "", "data": b""}, "mesh_use_embedded_materials": False,
    }  # fmt: skip


CUBE, CYLINDER, LINE_STRIP = 1, 3, 4  # visualization_msgs/msg/Marker types


def markers(robot: str, t: int, result: StepResult, task: TaskSpec | None) -> list[dict]:
    """The arena's edge, the target, and the task's patches and obstacles, in the robot's odom frame."""
    h = task.arena_half_extent if task is not None else TaskSpec.model_fields["arena_half_extent"].default
    corners = ((-h, -h, 0.0), (h, -h, 0.0), (h, h, 0.0), (-h, h, 0.0), (-h, -h, 0.0))
    target = result.observation.target
    out = [
        _marker(robot, t, "arena", 0, LINE_STRIP, (0.0, 0.0, 0.0), (0.05, 0.0, 0.0), (1.0, 1.0, 1.0, 1.0),
                points=corners),
        _marker(robot, t, "target", 0, CYLINDER, (target.x, target.y, 0.25), (0.3, 0.3, 0.5), (1.0, 0.2, 0.1, 1.0)),
    ]  # fmt: skip
    for i, p in enumerate(task.patches if task is not None else ()):
        centre = ((p.x_min + p.x_max) / 2, (p.y_min + p.y_max) / 2, 0.005)
        size = (p.x_max - p.x_min, p.y_max - p.y_min, 0.01)
        out.append(_marker(robot, t, "patches", i, CUBE, centre, size, (*PATCH_COLOURS[p.kind], 0.6)))
    for i, b in enumerate(task.obstacles if task is not None else ()):
        out.append(_marker(robot, t, "obstacles", i, CUBE, (b.x, b.y, b.height / 2), (b.length, b.width, b.height),
                           (0.4, 0.4, 0.45, 1.0), yaw=b.yaw))  # fmt: skip
    return out
