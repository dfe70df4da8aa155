"""Demonstrations from an MCAP recording of teleop (docs/recordings.md, "Training from a recording"):
sarl's own (`sarl record`, a run's run.mcap) or a real TurtleBot 2's under ROS 2 (`ros2 bag record
/cmd_vel /odom`). Pure: a file in, `Demonstration`s out.

Each velocity command that is not a stop is paired with the newest odometry at or before it: the pose
gives (d, ω) and the bins against the target, the command the twist. The target comes from the command
line (a real robot's bag knows none) or else from sarl's own target markers. A recording with sarl's
episode events splits at their episode starts; any other recording is one demonstration.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from schemas.messages import Demonstration
from services.environment.config import EnvConfig
from services.environment.geometry import pg_success, relative_geometry
from services.recording.mcap_file import RecordingError, read_messages
from services.teleop.keys import nearest_discrete_action

TWIST, ODOMETRY = "geometry_msgs/msg/Twist", "nav_msgs/msg/Odometry"


def _topic(topics: dict[str, str], name: str, robot: str | None, path: Path) -> str:
    """The one topic whose last name is `name` (under /robot/ if given); RecordingError otherwise."""
    found = sorted(t for t in topics if t.rsplit("/", 1)[-1] == name and (robot is None or t == f"/{robot}/{name}"))
    if not found:
        raise RecordingError(f"{path}: no {name} topic{f' for robot {robot}' if robot else ''} (it has: "
                             f"{', '.join(sorted(topics)) or 'no topics'})")  # fmt: skip
    if len(found) > 1:
        raise RecordingError(f"{path}: several {name} topics ({', '.join(found)}): name the robot")
    return found[0]


def _yaw(q) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def demonstrations_from_mcap(path: Path, target: tuple[float, float] | None = None, robot: str | None = None,
                             config: EnvConfig | None = None) -> list[Demonstration]:  # fmt: skip
    """The demonstrations in `path`. RecordingError naming the file and what is missing or wrong: no
    cmd_vel or odom topic, another message type on one, no target known, no command paired with a pose,
    or a file that is not a whole MCAP."""
    config = config or EnvConfig()
    messages = sorted(read_messages(path), key=lambda m: m[3])  # stable: file order within one stamp
    topics: dict[str, str] = {}
    for topic, datatype, _, _ in messages:
        topics.setdefault(topic, datatype)
    cmd, odom = _topic(topics, "cmd_vel", robot, path), _topic(topics, "odom", robot, path)
    for topic, want in ((cmd, TWIST), (odom, ODOMETRY)):
        if topics[topic] != want:
            raise RecordingError(f"{path}: {topic} carries {topics[topic]}, expected {want}")
    namespace = cmd.rsplit("/", 1)[0]
    name = namespace.strip("/") or (robot or "tb0")
    episodes, pose, rows, known_target = [], None, [], target
    ended_well = False

    def close() -> None:
        nonlocal rows, ended_well
        if rows:
            s, b, tw, a, reached = zip(*rows, strict=True)  # reached: the PG success test at each pose
            episodes.append(Demonstration(robot=name, states=np.array(s), discrete_states=np.array(b, dtype=np.int64),
                                          twists=np.array(tw), action_indices=np.array(a, dtype=np.int64),
                                          success=ended_well or reached[-1]))  # fmt: skip
        rows, ended_well = [], False

    for topic, _, m, _ in messages:
        if topic == f"{namespace}/events":
            event = json.loads(m.data)
            if event.get("event") == "episode_start":
                close()
                pose = None
            elif event.get("event") == "episode_end":
                ended_well = bool(event.get("success"))
        elif topic == f"{namespace}/markers" and target is None:
            known_target = next(((mk.pose.position.x, mk.pose.position.y) for mk in m.markers if mk.ns == "target"),
                                known_target)  # fmt: skip
        elif topic == odom:
            p = m.pose.pose
            pose = (p.position.x, p.position.y, _yaw(p.orientation))
        elif topic == cmd and pose is not None:
            linear, angular = m.linear.x, m.angular.z
            if linear == 0.0 and angular == 0.0:
                continue  # idle: says nothing of the user's choice (as sarl teleop --record)
            if known_target is None:
                raise RecordingError(f"{path}: no target known for its commands: give the target's position")
            g = relative_geometry(*pose, *known_target)
            rows.append(((g.d, g.omega_deg), g.bins(config.distance_bins), (linear, angular),
                         nearest_discrete_action(linear, angular), pg_success(g.d, g.omega_deg)))  # fmt: skip
    close()
    if not episodes:
        raise RecordingError(f"{path}: no velocity command on {cmd} comes after a pose on {odom}")
    return episodes
