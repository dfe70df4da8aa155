"""The task family: the paper's five friction tasks, a sampled friction distribution, terrain patches
and obstacle layouts. Pure functions over `schemas.messages.TaskSpec`; no pybullet, no network.

Paper tasks (Lee et al. 2014, Gazebo (μ1, μ2)):

| index | (μ1, μ2)  | regime (measured, `tests/unit/test_tasks_physics.py`)            |
|-------|-----------|------------------------------------------------------------------|
| 1     | (100, 50) | grippy: traction saturated                                       |
| 2     | (5, 5)    | grippy: physically the same as task 1 (both saturate near μ = 2) |
| 3     | (10, 0.1) | good rolling grip, no side grip: skids outward in turns          |
| 4     | (0.1, 50) | wheelspin: slow acceleration, turns understeer                   |
| 5     | (0.2, 0.2)| slippery everywhere                                              |

Sampled families (index >= 6), μ1 and μ2 drawn independently and log-uniformly:

- ``skid`` (default): μ1 (rolling) in [2, 10], μ2 (side) in [0.02, 0.2], the regime of paper task 3: the
  wheels grip along their rolling direction but hardly sideways, so a robot that turns at speed skids
  outward. It is where the dynamics change what a good controller does: θ_u succeeds on every isotropic,
  slippery and wheelspin pair measured, and fails here once μ1/μ2 passes about 50, while a slower
  controller of the same class still arrives (docs/learning.md, "The task family", has the table).
- ``broad``: both in [0.05, 5], ice-like to saturated grip, every qualitative regime of the paper's pairs;
  θ_u succeeds on nearly all of it, so it has little transfer headroom.
- ``rescue``: every task factor drawn at once (`family.py`, docs/family.md): ground, a worn wheel, a
  miscalibrated bearing, latency, payload, a time limit, noisy sensors and dropouts.

A tasks file (`load_task_file`, `sarl world_control --tasks-file`) puts tasks of the user's own at given
indices, every factor as the file says. Every task the catalog gives carries its descriptor
(`family.descriptor`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from pydantic import TypeAdapter, ValidationError

from schemas.messages import Obstacle, TaskSpec, TerrainPatch
from services.world_control.rescue_family import TERRAIN_FRICTION, sample_rescue_task, with_descriptor

PAPER_FRICTIONS: dict[int, tuple[float, float]] = {
    1: (100.0, 50.0),
    2: (5.0, 5.0),
    3: (10.0, 0.1),
    4: (0.1, 50.0),
    5: (0.2, 0.2),
}

#: (μ1 range, μ2 range) of each sampled family.
FAMILIES: dict[str, tuple[tuple[float, float], tuple[float, float]]] = {
    "skid": ((2.0, 10.0), (0.02, 0.2)),
    "broad": ((0.05, 5.0), (0.05, 5.0)),
}
#: Every family a catalog can sample: the friction-only ones, and the one of every factor.
ALL_FAMILIES: tuple[str, ...] = (*FAMILIES, "rescue")
#: The family a catalog samples unless told otherwise (`sarl world_control --family`, `sarl tasks --family`).
DEFAULT_FAMILY = "skid"

#: Robot footprint radius used for free-space checks (base cylinder 0.177 m plus a margin), m.
ROBOT_CLEARANCE = 0.25


def paper_task(index: int, arena_half_extent: float = 5.0) -> TaskSpec:
    """Paper task 1-5."""
    if index not in PAPER_FRICTIONS:
        raise ValueError(f"paper task index must be 1-5, got {index}")
    mu1, mu2 = PAPER_FRICTIONS[index]
    return TaskSpec(
        index=index, name=f"paper-{index} ({mu1:g},{mu2:g})", mu1=mu1, mu2=mu2, arena_half_extent=arena_half_extent
    )


def sample_friction_task(
    rng: np.random.Generator, index: int = 0, arena_half_extent: float = 5.0, family: str = DEFAULT_FAMILY
) -> TaskSpec:
    """Draw one friction task from a documented log-uniform family (`FAMILIES`)."""
    if family not in FAMILIES:
        raise ValueError(f"task family must be one of {', '.join(FAMILIES)}, got {family!r}")
    mu1, mu2 = (float(10.0 ** rng.uniform(math.log10(lo), math.log10(hi))) for lo, hi in FAMILIES[family])
    return TaskSpec(
        index=index,
        name=f"sampled-{index} ({mu1:.3g},{mu2:.3g})",
        mu1=round(mu1, 6),
        mu2=round(mu2, 6),
        arena_half_extent=arena_half_extent,
    )


class TaskCatalog:
    """Task i for every i >= 1: the paper's five, then the sampled family.

    Sampled task i is drawn from its own generator, spawned from (seed, i), so it does not depend on
    which other tasks were asked for or in what order.
    """

    def __init__(
        self,
        seed: int = 0,
        arena_half_extent: float = 5.0,
        size: int = 1000,
        terrain: str = "none",
        obstacles: str = "none",
        family: str = DEFAULT_FAMILY,
        own: Mapping[int, TaskSpec] | None = None,
    ) -> None:
        """`own`: tasks that replace the catalog's at their indices (`load_task_file`)."""
        if family not in ALL_FAMILIES:
            raise ValueError(f"task family must be one of {', '.join(ALL_FAMILIES)}, got {family!r}")
        self.family = family
        if size < 5:
            raise ValueError(f"catalog size must be >= 5 (the paper tasks), got {size}")
        self.seed, self.arena_half_extent, self.size = seed, arena_half_extent, size
        self.terrain, self.obstacles = terrain, obstacles
        self.own = dict(own or {})
        if self.own and max(self.own) > size:
            raise ValueError(f"task index {max(self.own)} of the tasks file is beyond the catalog's {size}")
        patch_layout(terrain, arena_half_extent)  # fail fast on unknown names
        obstacle_layout(obstacles, arena_half_extent)

    def __len__(self) -> int:
        return self.size

    def get(self, index: int) -> TaskSpec:
        if not 1 <= index <= self.size:
            raise ValueError(f"task index must be in 1..{self.size}, got {index}")
        if index in self.own:
            return with_descriptor(self.own[index])  # the user's task as written: no layout added
        if index in PAPER_FRICTIONS:
            task = paper_task(index, self.arena_half_extent)
            described = False
        else:
            rng = np.random.default_rng(np.random.SeedSequence([self.seed, index]))
            described = self.family == "rescue"
            if described:
                task = sample_rescue_task(rng, index, self.arena_half_extent)
            else:
                task = sample_friction_task(rng, index, self.arena_half_extent, self.family)
        layout = {"obstacles": obstacle_layout(self.obstacles, self.arena_half_extent)}
        if self.terrain != "none" or not task.patches:  # a terrain layout replaces a family's own patches
            layout["patches"] = patch_layout(self.terrain, self.arena_half_extent)
        task = task.model_copy(update=layout)
        # Only the family's draws and the user's own tasks carry a descriptor: the paper's tasks and the
        # friction families stay as they were, so a zero-shot learner behaves on them as before (docs/family.md).
        return with_descriptor(task) if described else task


_TASK_LIST = TypeAdapter(list[TaskSpec])


def load_task_file(path: Path) -> dict[int, TaskSpec]:
    """A JSON list of TaskSpec objects, each with its `index` (>= 1, each once), by index. ValueError in one
    line naming the file, the task's position and the field with its bound."""
    try:
        tasks = _TASK_LIST.validate_python(json.loads(Path(path).read_text()))
    except ValidationError as exc:
        wrong = "; ".join(f"task {'.'.join(map(str, e['loc'])) or '(top)'}: {e['msg']}" for e in exc.errors())
        raise ValueError(f"bad tasks file {path}: {wrong}") from None
    except (OSError, ValueError) as exc:
        raise ValueError(f"bad tasks file {path}: {exc}") from None
    by_index: dict[int, TaskSpec] = {}
    for position, task in enumerate(tasks):
        if task.index is None or task.index < 1 or task.index in by_index:
            why = "has no index >= 1" if task.index is None or task.index < 1 else f"repeats index {task.index}"
            raise ValueError(f"bad tasks file {path}: task {position} {why}")
        by_index[task.index] = task
    return by_index


# ------------------------------------------------------------------------------------- terrain


def terrain_patch(kind: str, x_min: float, y_min: float, x_max: float, y_max: float) -> TerrainPatch:
    """A sand or carpet rectangle with that kind's friction."""
    if kind not in TERRAIN_FRICTION:
        raise ValueError(f"terrain kind must be one of {sorted(TERRAIN_FRICTION)}, got {kind!r}")
    mu1, mu2 = TERRAIN_FRICTION[kind]
    return TerrainPatch(kind=kind, x_min=x_min, y_min=y_min, x_max=x_max, y_max=y_max, mu1=mu1, mu2=mu2)


#: The named terrain and obstacle layouts (`patch_layout`, `obstacle_layout`).
TERRAINS = ("none", "sand_carpet")
LAYOUTS = ("none", "walls", "maze")


def patch_layout(name: str, arena_half_extent: float = 5.0) -> tuple[TerrainPatch, ...]:
    """Named patch layouts: "none"; "sand_carpet" (a sand band and a carpet square)."""
    h = arena_half_extent
    if name == "none":
        return ()
    if name == "sand_carpet":
        return (
            terrain_patch("sand", -0.6 * h, -h, -0.1 * h, h),
            terrain_patch("carpet", 0.2 * h, -0.5 * h, 0.7 * h, 0.5 * h),
        )
    raise ValueError(f"unknown terrain layout {name!r} ({', '.join(TERRAINS)})")


def friction_at(task: TaskSpec, x: float, y: float) -> tuple[float, float]:
    """(μ1, μ2) of the ground at (x, y): the last patch containing the point, else the task's own."""
    for patch in reversed(task.patches):
        if patch.x_min <= x <= patch.x_max and patch.y_min <= y <= patch.y_max:
            return patch.mu1, patch.mu2
    return task.mu1, task.mu2


# ----------------------------------------------------------------------------------- obstacles


def wall(x0: float, y0: float, x1: float, y1: float, thickness: float = 0.1, height: float = 0.3) -> Obstacle:
    """A wall segment from (x0, y0) to (x1, y1)."""
    length = math.hypot(x1 - x0, y1 - y0)
    if length <= 0:
        raise ValueError("wall needs two distinct end points")
    return Obstacle(
        x=(x0 + x1) / 2,
        y=(y0 + y1) / 2,
        yaw=math.atan2(y1 - y0, x1 - x0),
        length=length + thickness,
        width=thickness,
        height=height,
    )


def obstacle_layout(name: str, arena_half_extent: float = 5.0) -> tuple[Obstacle, ...]:
    """Named obstacle layouts: "none"; "walls" (three free-standing walls); "maze" (a simple maze)."""
    h = arena_half_extent
    if name == "none":
        return ()
    if name == "walls":
        return (
            wall(-0.5 * h, 0.3 * h, 0.1 * h, 0.3 * h),
            wall(0.4 * h, -0.6 * h, 0.4 * h, 0.1 * h),
            wall(-0.7 * h, -0.4 * h, -0.2 * h, -0.6 * h),
        )
    if name == "maze":
        g = 0.8 * h  # outer square with two openings, inner cross-walls forming corridors
        return (
            wall(-g, -g, g, -g),
            wall(-g, g, 0.3 * g, g),
            wall(-g, -g, -g, 0.4 * g),
            wall(g, -0.4 * g, g, g),
            wall(-0.5 * g, -0.5 * g, -0.5 * g, 0.6 * g),
            wall(0.0, 0.0, 0.6 * g, 0.0),
            wall(0.0, -g, 0.0, -0.5 * g),
            wall(0.3 * g, 0.5 * g, 0.3 * g, g),
        )
    raise ValueError(f"unknown obstacle layout {name!r} ({', '.join(LAYOUTS)})")


def distance_to_obstacle(x: float, y: float, obstacle: Obstacle) -> float:
    """Euclidean distance from (x, y) to the obstacle's footprint rectangle (0 inside), m."""
    c, s = math.cos(obstacle.yaw), math.sin(obstacle.yaw)
    dx, dy = x - obstacle.x, y - obstacle.y
    lx, ly = c * dx + s * dy, -s * dx + c * dy
    ex = max(abs(lx) - obstacle.length / 2, 0.0)
    ey = max(abs(ly) - obstacle.width / 2, 0.0)
    return math.hypot(ex, ey)


def is_free(x: float, y: float, obstacles: Sequence[Obstacle], clearance: float = ROBOT_CLEARANCE) -> bool:
    """True if a disc of radius `clearance` at (x, y) touches no obstacle."""
    return all(distance_to_obstacle(x, y, o) > clearance for o in obstacles)
