"""Motion signatures of a task: how the robot moves on that ground under three fixed manoeuvres.

Each manoeuvre starts at rest at the origin, heading +x, and holds one command for `seconds`:

- straight (1.5 m/s, 0): forward distance, m (ideal kinematics: 1.5 m/s x t);
- arc (1.5 m/s, 1.5 rad/s): accumulated yaw, degrees, and mean side-slip speed, m/s (velocity along
  the axle; zero for pure rolling);
- spin (0, 1.5 rad/s): accumulated yaw, degrees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from schemas.messages import TaskSpec
from services.environment.robot import wheel_speeds
from services.environment.sim import TurtleBotSim


@dataclass(frozen=True)
class MotionSignature:
    straight_m: float
    arc_yaw_deg: float
    arc_side_slip: float
    spin_yaw_deg: float


def _hold(sim: TurtleBotSim, task: TaskSpec, command: tuple[float, float], steps: int) -> tuple[float, float, float]:
    """Returns (x reached, yaw turned in degrees, mean |side-slip speed|)."""
    sim.build(task, (0.0, 0.0, 0.0), (task.arena_half_extent - 0.1, task.arena_half_extent - 0.1))
    x, y, yaw = sim.pose()
    turned, slip = 0.0, 0.0
    for _ in range(steps):
        sim.drive(*wheel_speeds(*command))
        x1, y1, yaw1 = sim.pose()
        turned += math.remainder(yaw1 - yaw, 2.0 * math.pi)
        vx, vy = (x1 - x) * sim.control_hz, (y1 - y) * sim.control_hz
        slip += abs(-math.sin(yaw1) * vx + math.cos(yaw1) * vy)
        x, y, yaw = x1, y1, yaw1
    return x, math.degrees(turned), slip / steps


def motion_signature(task: TaskSpec, seconds: float = 3.0, sim: TurtleBotSim | None = None) -> MotionSignature:
    """Measure the three manoeuvres on `task` (a large arena is used so nothing leaves it)."""
    own = sim is None
    sim = sim or TurtleBotSim()
    wide = task.model_copy(update={"arena_half_extent": max(task.arena_half_extent, 10.0)})
    steps = round(seconds * sim.control_hz)
    try:
        straight, _, _ = _hold(sim, wide, (1.5, 0.0), steps)
        _, arc_yaw, arc_slip = _hold(sim, wide, (1.5, 1.5), steps)
        _, spin_yaw, _ = _hold(sim, wide, (0.0, 1.5), steps)
    finally:
        if own:
            sim.close()
    return MotionSignature(straight, arc_yaw, arc_slip, spin_yaw)
