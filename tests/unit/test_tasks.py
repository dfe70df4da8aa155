"""The task family: paper tasks, the sampled distribution, terrain, obstacles, validation, mapping."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest
from pydantic import ValidationError

from schemas.messages import Obstacle, TaskSpec, TerrainPatch
from services.world_control import friction, tasks
from services.world_control.rescue_family import with_descriptor


def test_paper_tasks_by_index():
    assert [(tasks.paper_task(i).mu1, tasks.paper_task(i).mu2) for i in range(1, 6)] == [
        (100, 50),
        (5, 5),
        (10, 0.1),
        (0.1, 50),
        (0.2, 0.2),
    ]
    with pytest.raises(ValueError, match="1-5"):
        tasks.paper_task(6)


@pytest.mark.parametrize("family", ["skid", "broad"])
def test_sampler_is_seeded_and_log_uniform_in_its_family(family):
    a = [tasks.sample_friction_task(np.random.default_rng(3), i, family=family) for i in range(5)]
    b = [tasks.sample_friction_task(np.random.default_rng(3), i, family=family) for i in range(5)]
    assert a == b
    rng = np.random.default_rng(0)
    mus = np.array([(t.mu1, t.mu2) for t in (tasks.sample_friction_task(rng, family=family) for _ in range(2000))])
    for column, (lo, hi) in enumerate(tasks.FAMILIES[family]):
        assert mus[:, column].min() >= lo and mus[:, column].max() <= hi
        logs = np.log10(mus[:, column])
        assert abs(logs.mean() - (math.log10(lo) + math.log10(hi)) / 2) < 0.05  # log-uniform
    if family == "skid":  # grip along the wheels, little sideways: μ1/μ2 from 10 to 500
        assert (mus[:, 0] / mus[:, 1] >= 10).all() and (mus[:, 0] / mus[:, 1] > 50).mean() > 0.4


def test_unknown_family_is_named():
    with pytest.raises(ValueError, match="skid, broad"):
        tasks.TaskCatalog(family="icy")


def test_catalog_indices_are_stable_and_independent_of_order():
    c1, c2 = tasks.TaskCatalog(seed=4), tasks.TaskCatalog(seed=4)
    forward = [c1.get(i) for i in range(1, 12)]
    backward = [c2.get(i) for i in reversed(range(1, 12))][::-1]
    assert forward == backward
    assert forward[0] == tasks.paper_task(1) and forward[0].descriptor == ()  # the paper's tasks: none
    assert all(t.descriptor == () for t in forward)  # nor the friction family's draws
    rescue = tasks.TaskCatalog(seed=4, family="rescue")
    assert rescue.get(1).descriptor == () and rescue.get(6) == with_descriptor(rescue.get(6))
    assert len(rescue.get(6).descriptor) == 15
    assert tasks.TaskCatalog(seed=5).get(6) != forward[5]
    with pytest.raises(ValueError, match="task index"):
        c1.get(0)
    with pytest.raises(ValueError, match="terrain layout"):
        tasks.TaskCatalog(terrain="lava")


def test_invalid_taskspec_names_the_field():
    with pytest.raises(ValidationError, match="mu1"):
        TaskSpec(mu1=-1.0, mu2=1.0)
    with pytest.raises(ValidationError, match="mu2"):
        TaskSpec(mu1=1.0, mu2=math.nan)
    with pytest.raises(ValidationError, match=r"patches\[0\] extends outside the arena"):
        TaskSpec(
            mu1=1,
            mu2=1,
            arena_half_extent=3.0,
            patches=(TerrainPatch(x_min=2, y_min=0, x_max=4, y_max=1, mu1=1, mu2=1),),
        )
    with pytest.raises(ValidationError, match=r"obstacles\[0\] extends outside the arena"):
        TaskSpec(mu1=1, mu2=1, arena_half_extent=3.0, obstacles=(Obstacle(x=2.9, y=0, length=1, width=0.1),))
    with pytest.raises(ValidationError, match="x_min < x_max"):
        TerrainPatch(x_min=1, y_min=0, x_max=0, y_max=1, mu1=1, mu2=1)


def test_layouts_fit_their_arena_and_leave_room():
    for arena in (3.0, 5.0, 10.0):
        for name in ("walls", "maze"):
            obstacles = tasks.obstacle_layout(name, arena)
            TaskSpec(mu1=1, mu2=1, arena_half_extent=arena, obstacles=obstacles)  # validates inside arena
            free = [
                tasks.is_free(x, y, obstacles)
                for x in np.linspace(-arena, arena, 15)
                for y in np.linspace(-arena, arena, 15)
            ]
            assert 0.3 < np.mean(free) < 1.0
        TaskSpec(mu1=1, mu2=1, arena_half_extent=arena, patches=tasks.patch_layout("sand_carpet", arena))


def test_friction_at_uses_last_matching_patch():
    sand = tasks.terrain_patch("sand", -1, -1, 1, 1)
    carpet = tasks.terrain_patch("carpet", 0, 0, 2, 2)
    task = TaskSpec(mu1=5, mu2=5, patches=(sand, carpet))
    assert tasks.friction_at(task, -0.5, -0.5) == tasks.TERRAIN_FRICTION["sand"]
    assert tasks.friction_at(task, 0.5, 0.5) == tasks.TERRAIN_FRICTION["carpet"]
    assert tasks.friction_at(task, 3, 3) == (5, 5)


def test_distance_to_rotated_obstacle():
    o = Obstacle(x=0, y=0, yaw=math.pi / 2, length=2.0, width=0.2)  # a wall along y
    assert tasks.distance_to_obstacle(0.0, 0.9, o) == 0.0
    assert tasks.distance_to_obstacle(1.1, 0.0, o) == pytest.approx(1.0)


def test_robot_mapping_clamps_before_ratios():
    f = friction.robot_frame(0.1, 50.0)
    assert f.wheels.lateral == 10.0  # clamped, not 50
    assert f.wheels.anisotropic == pytest.approx((0.01, 0.01, 1.0))  # 0.1/10, not 0.1/50
    assert friction.robot_frame(100, 50) == friction.robot_frame(10, 10)  # the clamp makes tasks 1, 2 alike
    assert f.ground.lateral == 1.0
    frictionless = friction.robot_frame(0.0, 0.0)
    assert frictionless.wheels.lateral == 0.0


def test_gazebo_world_mapping():
    f = friction.gazebo_world(10.0, 0.1)
    assert f.ground.lateral == 10.0 and f.ground.anisotropic == pytest.approx((0.01, 1.0, 1.0))
    capped = friction.gazebo_world(100, 50, wheel_mu_cap=1.0)  # Gazebo's min rule with stock wheels
    assert capped.ground.lateral == 1.0
    with pytest.raises(ValueError, match="mu1"):
        friction.to_bullet(-1, 1)
    with pytest.raises(ValueError, match="friction_mode"):
        friction.to_bullet(1, 1, "magic")  # type: ignore[arg-type]


def test_a_tasks_file_puts_the_users_tasks_at_their_indices(tmp_path):
    path = tmp_path / "tasks.json"
    worn = {"index": 6, "name": "worn", "mu1": 2.0, "mu2": 0.5, "wheel_gain_left": 0.6, "latency_steps": 2}
    path.write_text(json.dumps([worn]))
    catalog = tasks.TaskCatalog(family="rescue", own=tasks.load_task_file(path))
    own, sampled = catalog.get(6), catalog.get(7)
    assert own.name == "worn" and own.wheel_gain_left == 0.6 and own.latency_steps == 2
    assert own.descriptor == with_descriptor(own).descriptor and len(own.descriptor) == 15
    assert sampled == tasks.TaskCatalog(family="rescue").get(7)  # the others as before
    for body, wrong in (
        ([{**worn, "latency_steps": 7}], "task 0.latency_steps: Input should be less than or equal to 3"),
        ([worn, worn], "task 1 repeats index 6"),
        ([{**worn, "index": None}], "task 0 has no index >= 1"),
        ({"index": 6}, "task (top): Input should be a valid list"),
    ):
        path.write_text(json.dumps(body))
        with pytest.raises(ValueError, match=re.escape(f"bad tasks file {path}: {wrong}")):
            tasks.load_task_file(path)
    with pytest.raises(ValueError, match="task index 2000 of the tasks file is beyond the catalog's 1000"):
        tasks.TaskCatalog(own={2000: own.model_copy(update={"index": 2000})})
