"""sarl's ROS 2 messages as nested dicts (services/recording/ros2_frames.py) to rclpy's message objects and
back; needs the `ros2` extra. A type is named as ROS 2 names it, "nav_msgs/msg/Odometry"."""

from __future__ import annotations

import contextlib
import importlib
from functools import cache
from typing import Any


@cache
def message_class(datatype: str) -> type:
    """The rclpy class of "pkg/msg/Name" (or the "pkg/Name" a field's type string gives)."""
    package, *_, name = datatype.split("/")
    return getattr(importlib.import_module(f"{package}.msg"), name)


def spin(executor) -> None:
    """`executor.spin()` until its context is shut down (which ends it with ExternalShutdownException)."""
    from rclpy.executors import ExternalShutdownException

    with contextlib.suppress(ExternalShutdownException):
        executor.spin()


def to_ros(datatype: str, fields: dict) -> Any:
    """A message of `datatype` with `fields` set (nested dicts for nested messages, lists for sequences)."""
    return fill(message_class(datatype)(), fields)


def fill(message: Any, fields: dict) -> Any:
    types = message.get_fields_and_field_types()
    for name, value in fields.items():
        kind = types[name]
        if isinstance(value, dict):
            fill(getattr(message, name), value)
        elif isinstance(value, list) and kind.startswith("sequence<") and "/" in kind:
            element = message_class(kind[len("sequence<") : -1].split(",")[0])
            setattr(message, name, [fill(element(), v) for v in value])
        else:
            setattr(message, name, value)
    return message
