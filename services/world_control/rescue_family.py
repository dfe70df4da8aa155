"""The `rescue` task family: what a search-and-rescue robot meets, each task a draw of every factor
(docs/family.md). Pure functions over TaskSpec; no pybullet.

A task's factors, drawn independently from the task's own generator (`FactorRanges`, the family's):

- ground: μ1, μ2 log-uniform; with probability `patch_chance` a sand or a carpet patch across the arena;
- robot: one wheel (left or right, even odds) worn to a gain in `wheel_gain`, the other whole; a bearing
  offset of a magnitude uniform in `bearing_offset` and either sign; a latency of 0 to `latency` control
  steps; a payload in `payload`;
- mission: a time limit in `time_limit` control steps; the arrival rule `arrival_turn_rate`, the same on
  every task;
- sensors: noise stds in `noise_d` and `noise_omega`, a visible range in `visible_range`, dropouts of
  chance `dropout_rate` and length `dropout_steps`.

The descriptor (`descriptor`) is every factor in the order of schemas' DESCRIPTOR_FIELDS: what
world_control publishes with the task and a learner may use; the robot's policy never sees it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from schemas.messages import DESCRIPTOR_FIELDS, TaskSpec, TerrainPatch

#: A time limit and a visible range that are not set stand in the descriptor as these.
UNSET_TIME_LIMIT, UNSET_VISIBLE_RANGE = 200.0, 30.0
#: Friction of the terrain kinds (Gazebo μ1, μ2): loose sand has little traction; carpet grips.
TERRAIN_FRICTION: dict[str, tuple[float, float]] = {"sand": (0.3, 0.25), "carpet": (2.0, 1.5)}


@dataclass(frozen=True)
class FactorRanges:
    """The ranges a family draws each factor from (see the module docstring); units as in TaskSpec."""

    mu1: tuple[float, float] = (0.3, 5.0)
    mu2: tuple[float, float] = (0.12, 5.0)
    patch_chance: float = 0.5
    # Milder faults (gains from 0.65, offsets 0.2-0.45 rad) left one compromise θ at 63% over the family;
    # these, with the arrival rule below, leave the best single θ found at 47% (docs/family.md, "What was
    # measured").
    wheel_gain: tuple[float, float] = (0.4, 0.7)
    bearing_offset: tuple[float, float] = (0.35, 0.6)
    latency: int = 2
    payload: tuple[float, float] = (0.0, 3.0)
    # A robot with a wheel at 0.4-0.7 drives straight at most that share of its speed: with limits of
    # 100-150 steps the tuned θ* of such tasks needed 113-124 steps on average and reached only 45-65% in
    # time, 100% at 200 (docs/family.md, "What was measured"), so the limits start at 140.
    time_limit: tuple[int, int] = (140, 200)
    noise_d: tuple[float, float] = (0.0, 0.05)
    noise_omega: tuple[float, float] = (0.0, 0.05)
    visible_range: tuple[float, float] = (4.0, 8.0)
    dropout_rate: tuple[float, float] = (0.0, 0.05)
    dropout_steps: tuple[int, int] = (0, 5)
    # The mission's arrival rule, the same on every task: a robot that turns faster than this (rad/s) as
    # it reaches the target has not arrived. Without it a high-gain θ that spins in place at the target
    # until the instantaneous success test fires served 62-66% of the family; with 0.5 it serves 32%
    # and each tuned θ* still 99% of its own task (docs/family.md, "What was measured").
    arrival_turn_rate: float | None = 0.5


RESCUE = FactorRanges()


def _patch(rng: np.random.Generator, h: float) -> TerrainPatch:
    """A sand or carpet band across the arena, a third of it wide, along x or y."""
    kind = "sand" if rng.random() < 0.5 else "carpet"
    lo = float(rng.uniform(-h, h / 3))
    band = (lo, lo + 2 * h / 3)
    mu1, mu2 = TERRAIN_FRICTION[kind]
    if rng.random() < 0.5:
        return TerrainPatch(kind=kind, x_min=band[0], x_max=band[1], y_min=-h, y_max=h, mu1=mu1, mu2=mu2)
    return TerrainPatch(kind=kind, x_min=-h, x_max=h, y_min=band[0], y_max=band[1], mu1=mu1, mu2=mu2)


def sample_rescue_task(
    rng: np.random.Generator, index: int = 0, arena_half_extent: float = 5.0, ranges: FactorRanges = RESCUE
) -> TaskSpec:
    """Draw one task of the family (every factor; the module docstring)."""
    r, h = ranges, arena_half_extent
    mu1, mu2 = (float(10.0 ** rng.uniform(math.log10(lo), math.log10(hi))) for lo, hi in (r.mu1, r.mu2))
    patches = (_patch(rng, h),) if rng.random() < r.patch_chance else ()
    worn = float(rng.uniform(*r.wheel_gain))
    left, right = (worn, 1.0) if rng.random() < 0.5 else (1.0, worn)
    factors = {
        "wheel_gain_left": round(left, 4),
        "wheel_gain_right": round(right, 4),
        "bearing_offset": round(float(rng.uniform(*r.bearing_offset)) * (1.0 if rng.random() < 0.5 else -1.0), 4),
        "latency_steps": int(rng.integers(0, r.latency + 1)),
        "payload": round(float(rng.uniform(*r.payload)), 3),
        "time_limit": int(rng.integers(r.time_limit[0], r.time_limit[1] + 1)),
        "noise_d": round(float(rng.uniform(*r.noise_d)), 4),
        "noise_omega": round(float(rng.uniform(*r.noise_omega)), 4),
        "visible_range": round(float(rng.uniform(*r.visible_range)), 3),
        "dropout_rate": round(float(rng.uniform(*r.dropout_rate)), 4),
        "dropout_steps": int(rng.integers(r.dropout_steps[0], r.dropout_steps[1] + 1)),
    }
    return TaskSpec(
        index=index,
        name=f"rescue-{index}",
        mu1=round(mu1, 6),
        mu2=round(mu2, 6),
        arena_half_extent=h,
        patches=patches,
        arrival_turn_rate=r.arrival_turn_rate,
        **factors,
    )


#: A task's kind: the sign of its bearing offset and the side of its worn wheel (`fault_kind`).
FAULT_KINDS = ("b+/right", "b-/left", "b+/left", "b-/right")


def fault_kind(task: TaskSpec) -> str:
    """The kind of a family task, its bearing offset's sign and its worn side ("b+/right": the reading too
    high, the right wheel worn): the two factors that decide its θ* (docs/family.md)."""
    side = "left" if task.wheel_gain_left < task.wheel_gain_right else "right"
    return f"b{'+' if task.bearing_offset > 0 else '-'}/{side}"


def _share(task: TaskSpec, kind: str) -> float:
    area = sum((p.x_max - p.x_min) * (p.y_max - p.y_min) for p in task.patches if p.kind == kind)
    return min(area / (2 * task.arena_half_extent) ** 2, 1.0)


def descriptor(task: TaskSpec) -> tuple[float, ...]:
    """The task's factors in the order of DESCRIPTOR_FIELDS."""
    values = {
        "log10_mu1": math.log10(max(task.mu1, 1e-6)),
        "log10_mu2": math.log10(max(task.mu2, 1e-6)),
        "sand_share": _share(task, "sand"),
        "carpet_share": _share(task, "carpet"),
        "time_limit": float(task.time_limit if task.time_limit is not None else UNSET_TIME_LIMIT),
        "visible_range": float(task.visible_range if task.visible_range is not None else UNSET_VISIBLE_RANGE),
    }
    return tuple(round(float(values.get(f, getattr(task, f, 0.0))), 6) for f in DESCRIPTOR_FIELDS)


def with_descriptor(task: TaskSpec) -> TaskSpec:
    """`task` carrying its descriptor, as world_control publishes it."""
    return task.model_copy(update={"descriptor": descriptor(task)})
