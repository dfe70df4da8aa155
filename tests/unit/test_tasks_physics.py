"""The paper's five tasks give measurably different motion, except (100,50) and (5,5), which coincide.
Terrain patches and obstacles act on the robot. Real pybullet."""

from __future__ import annotations

import numpy as np
import pytest

from schemas.messages import TaskSpec
from services.environment.config import EnvConfig
from services.environment.core import RescueEnvCore
from services.environment.signature import motion_signature
from services.environment.sim import TurtleBotSim
from services.world_control import tasks


@pytest.fixture(scope="module")
def signatures():
    sim = TurtleBotSim()
    yield {i: motion_signature(tasks.paper_task(i), sim=sim) for i in range(1, 6)}
    sim.close()


def _vector(s):
    return np.array([s.straight_m, s.arc_yaw_deg, s.arc_side_slip, s.spin_yaw_deg])


def test_grippy_tasks_1_and_2_coincide(signatures):
    a, b = _vector(signatures[1]), _vector(signatures[2])
    assert np.allclose(a, b, rtol=0.03, atol=0.02)


def test_other_tasks_differ_measurably(signatures):
    s = signatures
    grippy = s[1]
    assert grippy.straight_m > 4.3 and grippy.arc_yaw_deg > 240 and grippy.spin_yaw_deg > 250
    # (10, 0.1): rolling grip kept, no side grip: the arc skids outward at several times the side-slip
    assert s[3].arc_side_slip > 10 * grippy.arc_side_slip and s[3].arc_side_slip > 1.0
    assert s[3].straight_m < grippy.straight_m - 0.05
    # (0.1, 50): wheelspin: much shorter straight run and a far weaker arc
    assert s[4].straight_m < 0.8 * grippy.straight_m and s[4].arc_yaw_deg < 0.6 * grippy.arc_yaw_deg
    assert s[4].spin_yaw_deg < grippy.spin_yaw_deg - 5
    # (0.2, 0.2): slippery everywhere, between the two
    assert s[4].straight_m < s[5].straight_m < grippy.straight_m - 0.3
    assert s[4].arc_yaw_deg < s[5].arc_yaw_deg < grippy.arc_yaw_deg - 50
    vectors = {i: _vector(v) / _vector(grippy) for i, v in s.items()}
    for i in (3, 4, 5):
        for j in range(1, 6):
            if i != j:
                assert np.abs(vectors[i] - vectors[j]).max() > 0.05, (i, j)


def _drive_across(task: TaskSpec, steps: int = 25) -> float:
    core = RescueEnvCore(EnvConfig(), task)
    try:
        core.reset(np.random.default_rng(0), start=(-3.5, 0.0, 0.0), target=(4.0, 2.0), max_steps=1000)
        o = None
        for _ in range(steps):
            o = core.step(1.5, 0.0)
        return o.x
    finally:
        core.close()


def test_sand_patch_slows_the_robot_where_it_lies():
    grippy = tasks.paper_task(1)
    sand = grippy.model_copy(update={"patches": (tasks.terrain_patch("sand", -4.0, -1.0, 4.0, 1.0),)})
    sand_elsewhere = grippy.model_copy(update={"patches": (tasks.terrain_patch("sand", -4.0, 2.0, 4.0, 4.0),)})
    x_plain, x_sand, x_else = _drive_across(grippy), _drive_across(sand), _drive_across(sand_elsewhere)
    assert x_sand < x_plain - 0.2  # slip on sand costs distance
    assert x_else == pytest.approx(x_plain, abs=1e-9)  # a patch the robot never touches changes nothing


def test_carpet_patch_gives_grip_on_slippery_ground():
    slippery = tasks.paper_task(5)
    carpet = slippery.model_copy(update={"patches": (tasks.terrain_patch("carpet", -4.0, -1.0, 4.0, 1.0),)})
    assert _drive_across(carpet) > _drive_across(slippery) + 0.2


def test_wall_blocks_the_robot():
    wall = tasks.wall(0.0, -1.0, 0.0, 1.0)
    blocked = tasks.paper_task(1).model_copy(update={"obstacles": (wall,)})
    assert _drive_across(tasks.paper_task(1), steps=35) > 1.0
    x_blocked = _drive_across(blocked, steps=35)
    assert -0.05 - 0.177 - 0.05 < x_blocked < -0.05 - 0.177 + 0.02  # base pressed against the wall face


def test_starts_and_targets_avoid_the_maze_walls():
    maze = tasks.paper_task(1).model_copy(update={"obstacles": tasks.obstacle_layout("maze")})
    core = RescueEnvCore(EnvConfig(), maze)
    try:
        rng = np.random.default_rng(1)
        for _ in range(30):
            o = core.reset(rng)
            assert tasks.is_free(o.x, o.y, maze.obstacles, clearance=0.2)
            assert tasks.is_free(*o.target, maze.obstacles, clearance=0.2)
    finally:
        core.close()
