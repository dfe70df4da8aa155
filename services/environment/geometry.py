"""The paper's state, discretization and rewards, as pure functions (docs/environment.md, "Readings of the paper").

Readings (``reward_reading``):

- ``"signed"`` (default): ω is signed in (-180, 180] degrees, CCW positive. Q success is
  [d] < 1 and |[ω]/12| < 2, i.e. d < 0.5 m and |ω| < 18°; PG success is d < 0.55 m and
  |ω| < 0.2 rad (11.5°). [x] is round-half-up, ``floor(x + 0.5)``.
- ``"literal"``: the paper's text with ω on [0, 360): Q success [d] < 1 and [ω]/12 < 2 (so
  0 <= ω < 18°, one-sided); PG success d < 0.55 and ω < 0.2 (degrees, as printed), which is almost
  never reachable. Kept to measure what the sensible reading changes.

Rewards: Q: +100 on success, else -1. PG: +100 on success, else -0.5 |v_l| with v_l after clipping.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from schemas.messages import ANGLE_BINS

ANGLE_BIN_DEG = 12.0
Q_SUCCESS_REWARD, Q_STEP_REWARD = 100.0, -1.0
PG_SUCCESS_REWARD, PG_MOTION_COST = 100.0, 0.5
Reading = Literal["signed", "literal"]


def wrap180(deg: float) -> float:
    """Wrap an angle to (-180, 180] degrees."""
    w = math.fmod(deg, 360.0)
    if w <= -180.0:
        w += 360.0
    elif w > 180.0:
        w -= 360.0
    return w


def wrap360(deg: float) -> float:
    """Wrap an angle to [0, 360) degrees."""
    w = math.fmod(deg, 360.0)
    if w < 0.0:
        w += 360.0
    return 0.0 if w >= 360.0 else w


def round_half_up(x: float) -> int:
    """[x] = floor(x + 0.5), the paper's rounding (Python's round() is banker's rounding)."""
    return math.floor(x + 0.5)


def angle_bin(deg: float) -> int:
    """[angle]/12 = round(angle/12) mod 30: 12-degree bins with 0 centred on 0°."""
    return round_half_up(deg / ANGLE_BIN_DEG) % ANGLE_BINS


def distance_bin(d: float, n_bins: int) -> int:
    """[d] = round(d), capped at n_bins - 1 so that the table stays finite."""
    return min(round_half_up(d), n_bins - 1)


@dataclass(frozen=True)
class RelativeGeometry:
    """The target as the robot sees it. d in m; angles in degrees."""

    d: float
    omega_deg: float  # (-180, 180], CCW from heading to target
    beta_deg: float  # [0, 360), world angle of the robot→target vector
    zeta_deg: float  # [0, 360), world heading

    def bins(self, n_distance_bins: int) -> tuple[int, int, int, int]:
        """([d], [ω]/12, [β]/12, [ζ]/12)."""
        return (
            distance_bin(self.d, n_distance_bins),
            angle_bin(self.omega_deg),
            angle_bin(self.beta_deg),
            angle_bin(self.zeta_deg),
        )


def relative_geometry(x: float, y: float, yaw: float, tx: float, ty: float) -> RelativeGeometry:
    """(d, ω, β, ζ) of a target at (tx, ty) seen from a robot at (x, y) heading `yaw` (rad)."""
    dx, dy = tx - x, ty - y
    beta = math.degrees(math.atan2(dy, dx))
    zeta = math.degrees(yaw)
    return RelativeGeometry(
        d=math.hypot(dx, dy), omega_deg=wrap180(beta - zeta), beta_deg=wrap360(beta), zeta_deg=wrap360(zeta)
    )


def q_success(d: float, omega_deg: float, reading: Reading = "signed") -> bool:
    """Q-learning success: [d] < 1 and [ω]/12 < 2 (|·| under the signed reading)."""
    if round_half_up(d) >= 1:
        return False
    if reading == "signed":
        return abs(round_half_up(omega_deg / ANGLE_BIN_DEG)) < 2
    return round_half_up(wrap360(omega_deg) / ANGLE_BIN_DEG) < 2


def pg_success(
    d: float, omega_deg: float, reading: Reading = "signed", distance: float = 0.55, angle: float = 0.2
) -> bool:
    """PG success: d < 0.55 and ω < 0.2 (|ω| in radians under the signed reading)."""
    if d >= distance:
        return False
    if reading == "signed":
        return abs(math.radians(omega_deg)) < angle
    return wrap360(omega_deg) < angle


def q_reward(success: bool) -> float:
    """+100 on success, else -1."""
    return Q_SUCCESS_REWARD if success else Q_STEP_REWARD


def pg_reward(success: bool, applied_linear: float) -> float:
    """+100 on success, else -0.5 |v_l| (v_l after clipping, m/s)."""
    return PG_SUCCESS_REWARD if success else -PG_MOTION_COST * abs(applied_linear)


def exit_charge(applied_linear: float, steps_left: int) -> float:
    """The `exit` reward option's charge for leaving the arena: the motion cost of driving on at the
    speed it left with until the step limit, so that failing by leaving never pays more than failing by
    running out of time (under the paper's reward a faster exit costs less; docs/learning.md)."""
    return -PG_MOTION_COST * abs(applied_linear) * max(steps_left, 0)


#: Weights of the progress potential Φ(s) = -(K_D d + K_OMEGA |ω|), per m and per rad (docs/learning.md).
PROGRESS_K_D = 10.0
PROGRESS_K_OMEGA = 5.0


def progress_potential(d: float, omega_deg: float) -> float:
    """Φ(s) of the `progress` reward option: higher nearer the target and facing it."""
    return -(PROGRESS_K_D * d + PROGRESS_K_OMEGA * abs(math.radians(omega_deg)))


def progress_shaping(before: tuple[float, float], after: tuple[float, float]) -> float:
    """Φ(s') - Φ(s) for (d m, ω deg) before and after a step: potential-based shaping (Ng, Harada and
    Russell 1999), which leaves the optimal policies of the undiscounted episodic task unchanged."""
    return progress_potential(*after) - progress_potential(*before)
