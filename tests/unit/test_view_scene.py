"""The live view's scene (services/view/scene.py), without zenoh or rerun: what each message draws."""

from __future__ import annotations

import numpy as np
import pytest

from schemas.messages import EpisodeMetrics, Obstacle, PolicyParams, StepResult, TaskSpec, TerrainPatch
from services.view.scene import DRIVER_COLOURS, PATH_S, Scene
from tests.helpers import observation, trajectory


def state(step: int, x: float = 0.0, y: float = 0.0, by: str = "agent", end: bool = False, task: int = 1,
          robot: str = "tb0", episode: int = 0) -> StepResult:  # fmt: skip
    obs = observation().model_copy(update={"pose": observation().pose.model_copy(update={"x": x, "y": y})})
    return StepResult(robot=robot, episode=episode, step=step, observation=obs, reward=1.0 * step, terminated=end,
                      truncated=False, success=end, task_index=task, controlled_by=by, sim_time=0.1 * step)  # fmt: skip


def by_entity(logs) -> dict:
    out: dict = {}
    for log in logs:
        out.setdefault(log.entity, []).append(log)
    return out


def test_an_episode_draws_a_pose_per_state_and_its_path_in_stretches_by_driver_with_y_up():
    scene, logs = Scene(), []
    for step in range(12):
        logs += scene.step(state(step, x=0.1 * step, y=0.2 * step, by="teleop" if 4 <= step < 8 else "agent",
                                 end=step == 11), now=0.1 * step * PATH_S)  # fmt: skip
    drawn = by_entity(logs)
    assert len(drawn["tb0/arena/robot"]) == 12 and len(drawn["tb0/reward"]) == 11  # no reward for the reset
    paths = drawn["tb0/arena/path"]
    assert len(paths) == 3  # at the first step, after PATH_S of wall time (step 10), and at the end
    last = paths[-1].fields
    assert last["colors"] == [DRIVER_COLOURS["agent"], DRIVER_COLOURS["teleop"], DRIVER_COLOURS["agent"]]
    assert [len(s) for s in last["strips"]] == [4, 5, 5]  # a new stretch starts where the last one ended
    assert last["strips"][-1][-1] == pytest.approx((1.1, -2.2))  # rerun's y points down: the map's y negated
    texts = [log.fields["text"] for log in drawn["events"]]
    assert any("teleop takes over" in t for t in texts) and any("hands back" in t for t in texts)
    assert scene.robot("tb0").takeovers == 1
    assert drawn["tb0/episode/steps"][0].fields["scalars"] == 11


def test_the_task_heard_on_env_world_is_drawn_with_its_episode_in_either_order_and_only_when_it_changes():
    scene = Scene()
    sand = TerrainPatch(kind="sand", x_min=0, y_min=1, x_max=2, y_max=3, mu1=5, mu2=5)
    task = TaskSpec(index=7, name="sand", mu1=100, mu2=50, patches=(sand,),
                    obstacles=(Obstacle(x=1.0, y=1.0, length=2.0, width=1.0, yaw=np.pi / 2),))  # fmt: skip
    assert scene.robot("tb0").world(task) == []  # its episode has not begun: drawn with its first state
    first = by_entity(scene.step(state(0, task=7)))
    assert first["tb0/arena/patches"][0].fields["mins"] == [(0, -3)] and first["tb0/arena/patches"][0].fields[
        "sizes"] == [(2, 2)]  # fmt: skip
    outline = np.array(first["tb0/arena/obstacles"][0].fields["strips"][0])
    assert np.ptp(outline[:, 0]) == pytest.approx(1.0) and np.ptp(outline[:, 1]) == pytest.approx(2.0)  # turned 90°
    assert "task 7 (sand)" in first["events"][0].fields["text"]
    scene.step(state(1, end=True, task=7))
    assert scene.robot("tb0").world(task) == []  # the same task again: nothing to redraw, no event
    again = by_entity(scene.step(state(0, task=7, episode=1)))
    assert "tb0/arena/patches" not in again and "events" not in again and "tb0/arena/target" in again
    late = by_entity(scene.step(state(0, task=8, episode=2)))  # task 8's first state before its TaskSpec
    assert "tb0/arena/bounds" not in late and "task 8 after task 7" in late["events"][0].fields["text"]
    drawn = by_entity(scene.robot("tb0").world(task.model_copy(update={"index": 8, "patches": ()})))
    assert drawn["tb0/arena/patches"][0].fields["mins"] == []  # drawn on arrival: task 8 has no patches


def test_evaluation_success_is_per_block_and_a_training_episode_ends_the_block():
    scene = Scene()

    def metrics(success: bool, evaluation: str = "start", task: int = 2) -> list:
        m = EpisodeMetrics(robot="tb1", episode=0, task_index=task, steps=5, total_reward=1.0, success=success,
                           final_d=0.1, final_omega_deg=0.0, distance_driven=1.0, evaluation=evaluation)  # fmt: skip
        return [log.fields["scalars"] for log in scene.metrics(m) if log.entity == f"evaluation/task_{task}/tb1"]

    assert metrics(True) + metrics(False) + metrics(True) == [1.0, 0.5, pytest.approx(2 / 3)]
    assert metrics(True, evaluation="") == []  # training: not an evaluation
    assert metrics(False) == [0.0]  # a new block
    assert metrics(True, evaluation="end") == [1.0]


def test_policies_show_theta_basis_and_code_and_a_new_algorithm_is_a_swap():
    scene = Scene()
    L = np.arange(8.0).reshape(4, 2)
    ella = PolicyParams(algorithm="pg-ella", task_index=3, version=1, theta=np.ones((2, 2)), latent_basis=L,
                        latent_code=np.array([0.5, -1.0]))  # fmt: skip
    drawn = by_entity(scene.policy(ella))
    assert np.array_equal(drawn["learner/basis"][0].fields["data"], L)
    assert np.array_equal(drawn["learner/code"][0].fields["values"], [0.5, -1.0]) and "events" not in drawn
    plain = PolicyParams(algorithm="reinforce", task_index=3, version=2, theta=np.ones((2, 2)))
    swapped = by_entity(scene.policy(plain))
    assert "now from reinforce (was pg-ella)" in swapped["events"][0].fields["text"] and "learner/basis" not in swapped
    assert scene.counts["swaps"] == 1
    with pytest.raises(ValueError, match="latent_basis has 4 rows, theta 6 weights"):
        PolicyParams(algorithm="pg-ella", task_index=3, version=1, theta=np.ones((2, 3)), latent_basis=L)


def test_a_trajectory_draws_its_commands_at_its_states_times_once_and_a_resend_or_restart_is_an_event():
    scene = Scene()
    for step in range(6):
        scene.step(state(step, end=step == 5))
    first = trajectory("tb0", 0, h=5).model_copy(update={"run": "run-a"})
    drawn = by_entity(scene.trajectory(first))
    linear = drawn["tb0/velocity/command/linear"]
    assert [log.fields["scalars"] for log in linear] == pytest.approx(first.actions[:, 0])
    assert [log.sim_s for log in linear] == pytest.approx([0.1 * k for k in range(1, 6)])  # the states they led to
    again = by_entity(scene.trajectory(first))
    assert "trajectory 0 resent" in again["events"][0].fields["text"] and "tb0/velocity/command/linear" not in again
    unseen = trajectory("tb0", 7, h=5).model_copy(update={"run": "run-a"})  # an episode the view never saw
    assert scene.trajectory(unseen) == []
    restarted = trajectory("tb0", 0).model_copy(update={"run": "run-b", "episode": 9})
    assert "agent restarted" in scene.trajectory(restarted)[0].fields["text"]


def test_a_service_restart_is_an_event():
    scene = Scene()
    key = "sarl/alive/learner/0"
    assert "learner/0 up" in scene.liveliness(key, True)[0].fields["text"]
    assert "went away" in scene.liveliness(key, False)[0].fields["text"]
    assert "back (restarted)" in scene.liveliness(key, True)[0].fields["text"]
    assert scene.counts["restarts"] == 1
