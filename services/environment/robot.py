"""The Kobuki / TurtleBot 2 base: dimensions and differential-drive kinematics.

The URDF (`assets/kobuki.urdf`) was written for this project from the published Kobuki dimensions
(docs/environment.md, "The robot"). Its base_link frame sits on the ground below the wheel axle.
"""

from __future__ import annotations

import math
from pathlib import Path

from schemas.messages import ACTION_LIMIT

URDF_PATH = Path(__file__).parent / "assets" / "kobuki.urdf"

WHEEL_RADIUS = 0.035  # m
WHEEL_SEPARATION = 0.230  # m, between the wheel contact points
BASE_RADIUS = 0.177  # m
BASE_MASS = 2.4  # kg
#: base_link origin -> centre of mass, in the base frame (as in the URDF's <inertial>), m.
COM_OFFSET = (0.01, 0.0, 0.0697)
#: Wheel centres in the base frame (left, right), m.
WHEEL_OFFSETS = ((0.0, WHEEL_SEPARATION / 2), (0.0, -WHEEL_SEPARATION / 2))
LEFT_WHEEL_JOINT, RIGHT_WHEEL_JOINT = "wheel_left_joint", "wheel_right_joint"
CASTER_LINKS = ("caster_front_link", "caster_back_link")


def yaw_of(qx: float, qy: float, qz: float, qw: float) -> float:
    """The rotation about z of a quaternion (x, y, z, w), rad."""
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def clip_command(linear: float, angular: float) -> tuple[float, float]:
    """Clip (v_l m/s, v_ω rad/s) to [-1.5, 1.5] each, as the paper does. NaN/inf are refused."""
    if not (math.isfinite(linear) and math.isfinite(angular)):
        raise ValueError(f"action must be finite, got (linear={linear!r}, angular={angular!r})")
    return (min(max(linear, -ACTION_LIMIT), ACTION_LIMIT), min(max(angular, -ACTION_LIMIT), ACTION_LIMIT))


def wheel_speeds(linear: float, angular: float) -> tuple[float, float]:
    """Differential drive: (v, ω) -> (left, right) wheel rates in rad/s.

    v_left = v - ω·b/2, v_right = v + ω·b/2 with b the wheel separation; each divided by the radius.
    """
    half = angular * WHEEL_SEPARATION / 2.0
    return (linear - half) / WHEEL_RADIUS, (linear + half) / WHEEL_RADIUS


def body_twist(left: float, right: float) -> tuple[float, float]:
    """Inverse of `wheel_speeds`: wheel rates (rad/s) -> (v m/s, ω rad/s)."""
    v_left, v_right = left * WHEEL_RADIUS, right * WHEEL_RADIUS
    return (v_left + v_right) / 2.0, (v_right - v_left) / WHEEL_SEPARATION
