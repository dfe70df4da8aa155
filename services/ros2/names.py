"""Robot ids as ROS 2 names, without rclpy (docs/ros2.md, "Names").

sarl's robot ids allow letters, digits, '_' and '-' (schemas/messages.py, RobotId); a ROS 2 name token
allows letters, digits and '_' only, and must not start with a digit (rcl's validation of topic names). A
robot whose id is not a token is refused, naming the rule, unless the bridge is given a namespace for it
(`sarl ros2 --namespace NAME`).
"""

from __future__ import annotations

import re

from schemas.errors import SarlError

#: A ROS 2 name token, as rcl validates one.
TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
RULE = "letters, digits and '_', not starting with a digit"


class RosNameError(SarlError, ValueError):
    """A robot id or namespace ROS 2 would reject (one line naming the rule)."""


def is_token(name: str) -> bool:
    return bool(TOKEN.fullmatch(name))


def namespaces(robots: tuple[str, ...], mapping: dict[str, str] | None = None) -> dict[str, str]:
    """robot -> the ROS 2 namespace its topics live under (`/NAME/odom`, ...): the robot id itself, or
    what `mapping` gives it. RosNameError naming the robot and the rule when one is not a token, or when
    two robots would share a namespace."""
    mapping = mapping or {}
    unknown = sorted(set(mapping) - set(robots))
    if unknown:
        raise RosNameError(f"--namespace names robots the bridge does not serve: {', '.join(unknown)}")
    out = {}
    for robot in robots:
        name = mapping.get(robot, robot)
        if not is_token(name):
            given = f"the namespace {name!r} given to robot {robot!r}" if robot in mapping else f"robot id {robot!r}"
            raise RosNameError(f"{given} is not a ROS 2 name ({RULE}); give it one with --namespace {robot}=NAME")
        out[robot] = name
    shared = sorted(n for n in set(out.values()) if list(out.values()).count(n) > 1)
    if shared:
        raise RosNameError(f"robots would share the ROS 2 namespace {shared[0]!r}: give each its own")
    return out


def parse_mapping(items: tuple[str, ...]) -> dict[str, str]:
    """`ROBOT=NAME` items as a dict; RosNameError naming a malformed one."""
    out = {}
    for item in items:
        robot, sep, name = item.partition("=")
        if not sep or not robot or not name:
            raise RosNameError(f"--namespace takes ROBOT=NAME, got {item!r}")
        out[robot] = name
    return out
