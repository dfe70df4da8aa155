"""The scripted demo of the foundation: one episode per paper task under a proportional controller.

The controller is the user policy the design notes probed: v_l = 0.8 d, v_ω = 2 ω (ω in radians),
clipped to ±1.5 by the environment. Same seed for every task, so the start and target are the same and
only the ground differs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from services.environment.core import RescueEnvCore
from services.world_control.tasks import PAPER_FRICTIONS, paper_task


@dataclass(frozen=True)
class ScriptedResult:
    task_index: int
    mu: tuple[float, float]
    steps: int
    distance_driven: float
    final_d: float
    final_omega_deg: float
    reached: bool
    total_reward: float


def proportional_command(d: float, omega_deg: float) -> tuple[float, float]:
    """(v_l, v_ω) = (0.8 d, 2 ω_rad)."""
    return 0.8 * d, 2.0 * math.radians(omega_deg)


def run_scripted(seed: int = 7) -> list[ScriptedResult]:
    core = RescueEnvCore()
    results = []
    try:
        for index, mu in PAPER_FRICTIONS.items():
            core.set_task(paper_task(index))
            o = core.reset(np.random.default_rng(seed))
            total = 0.0
            while not (o.terminated or o.truncated):
                o = core.step(*proportional_command(o.geometry.d, o.geometry.omega_deg))
                total += o.reward
            results.append(
                ScriptedResult(
                    index, mu, o.step, o.distance_driven, o.geometry.d, o.geometry.omega_deg, o.terminated, total
                )
            )
    finally:
        core.close()
    return results
