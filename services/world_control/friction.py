"""Gazebo (μ1, μ2) friction → pybullet contact parameters (docs/friction.md).

Gazebo/ODE bounds the two tangential contact forces independently, |F1| <= μ1 N along the first
friction direction and |F2| <= μ2 N across it, and combines two surfaces by taking the minimum.
Bullet multiplies the two bodies' `lateralFriction` (clamped at 10) and can scale friction per local
axis of a body with `anisotropicFriction`. Two mappings:

- ``"robot"`` (default): μ1 along the wheels' rolling direction, μ2 along their axle, set on the drive
  wheels as ``lateralFriction = m`` and ``anisotropicFriction = (μ1/m, μ1/m, μ2/m)`` in the wheel frame
  (its z axis is the axle), with m = max(μ1, μ2); the ground keeps friction 1 so the product is m.
  The dynamics then do not depend on the robot's heading, which is what an RL task wants.
- ``"gazebo_world"``: what a Gazebo ground without ``fdir1`` does, μ2 along world x and μ1 along world y,
  on the plane; wheels at 1, optionally capped (``wheel_mu_cap=1.0`` reproduces Gazebo's min rule with
  the stock Kobuki wheel μ of 1). Dynamics then depend on heading.

Each coefficient is clamped at 10 *before* the ratios are formed: feeding 50 to Bullet would be
clamped after multiplication and silently turn the ratio 0.1/50 into an effective 0.02.
Traction saturates for this robot near μ ≈ 2, so (100, 50) and (5, 5) are the same physical task.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

#: Bullet's clamp on a combined friction coefficient (btManifoldResult MAX_FRICTION).
BULLET_MAX_FRICTION = 10.0

FrictionMode = Literal["robot", "gazebo_world"]


@dataclass(frozen=True)
class SurfaceFriction:
    """pybullet `changeDynamics` friction arguments for one body or link."""

    lateral: float
    anisotropic: tuple[float, float, float] = (1.0, 1.0, 1.0)


@dataclass(frozen=True)
class BulletFriction:
    """Friction for the drive wheels and for the ground plane."""

    wheels: SurfaceFriction
    ground: SurfaceFriction


def _check(mu1: float, mu2: float) -> None:
    for name, mu in (("mu1", mu1), ("mu2", mu2)):
        if not (isinstance(mu, int | float) and math.isfinite(mu) and mu >= 0.0):
            raise ValueError(f"{name} must be a finite number >= 0, got {mu!r}")


def _ratios(a: float, b: float) -> tuple[float, float, float]:
    """(lateral m, a/m, b/m) with m = max(a, b); frictionless gives m = 0 and unit ratios."""
    m = max(a, b)
    if m == 0.0:
        return 0.0, 1.0, 1.0
    return m, a / m, b / m


def robot_frame(mu1: float, mu2: float) -> BulletFriction:
    """The default mapping: anisotropic friction on the wheels, μ1 rolling, μ2 axle."""
    _check(mu1, mu2)
    m1, m2 = min(mu1, BULLET_MAX_FRICTION), min(mu2, BULLET_MAX_FRICTION)
    m, r1, r2 = _ratios(m1, m2)
    return BulletFriction(wheels=SurfaceFriction(m, (r1, r1, r2)), ground=SurfaceFriction(1.0))


def gazebo_world(mu1: float, mu2: float, wheel_mu_cap: float | None = None) -> BulletFriction:
    """Gazebo without fdir1: μ2 on world x, μ1 on world y, on the ground; wheels isotropic."""
    _check(mu1, mu2)
    cap = BULLET_MAX_FRICTION if wheel_mu_cap is None else min(wheel_mu_cap, BULLET_MAX_FRICTION)
    if not cap > 0:
        raise ValueError(f"wheel_mu_cap must be > 0, got {wheel_mu_cap!r}")
    m1, m2 = min(mu1, cap), min(mu2, cap)
    m, r1, r2 = _ratios(m1, m2)
    return BulletFriction(wheels=SurfaceFriction(1.0), ground=SurfaceFriction(m, (r2, r1, 1.0)))


def to_bullet(
    mu1: float, mu2: float, mode: FrictionMode = "robot", wheel_mu_cap: float | None = None
) -> BulletFriction:
    """Map a Gazebo (μ1, μ2) pair with the named mapping."""
    if mode == "robot":
        return robot_frame(mu1, mu2)
    if mode == "gazebo_world":
        return gazebo_world(mu1, mu2, wheel_mu_cap)
    raise ValueError(f"friction_mode must be 'robot' or 'gazebo_world', got {mode!r}")
