"""The task factors, each on its own, on the real simulator and in the pure parts (services/environment/factors.py):
what each does to the robot or its readings, reproducibly, and a factor outside its bounds refused by name."""

from __future__ import annotations

import math

import numpy as np
import pytest

from schemas.messages import Action, ResetRequest, TaskSpec
from services.environment.factors import Actuators, Sensors
from services.environment.lockstep import LockstepEnv
from services.world_control.rescue_family import descriptor
from services.world_control.tasks import paper_task

GRIP = paper_task(1)
START = {"start": {"x": 0.0, "y": 0.0, "yaw": 0.0}, "target": {"x": 3.0, "y": 0.0}}


def _episode(env: LockstepEnv, task: TaskSpec, commands, seed: int = 1, **request):
    env.set_task(task)
    r = env.reset(ResetRequest.model_validate({"episode": 0, "seed": seed, **START, **request}))
    out = [r]
    for k, (v, w) in enumerate(commands):
        if r.terminated or r.truncated:
            break
        r = env.step(Action(episode=0, step=k, linear=v, angular=w))
        out.append(r)
    return out


def test_a_worn_wheel_turns_the_robot_toward_its_side(env):
    straight = [(0.5, 0.0)] * 20
    whole = _episode(env, GRIP, straight)[-1].observation.pose
    left = _episode(env, GRIP.model_copy(update={"wheel_gain_left": 0.6}), straight)[-1].observation.pose
    right = _episode(env, GRIP.model_copy(update={"wheel_gain_right": 0.6}), straight)[-1].observation.pose
    assert abs(whole.yaw) < 0.02 and left.yaw > 0.3 and right.yaw < -0.3  # a slow left wheel turns it left
    assert left.yaw == pytest.approx(-right.yaw, rel=0.05)


def test_latency_delays_every_command_by_its_steps(env):
    go = [(0.8, 0.0)] * 6
    poses = [r.observation.pose.x for r in _episode(env, GRIP.model_copy(update={"latency_steps": 2}), go)]
    now = [r.observation.pose.x for r in _episode(env, GRIP, go)]
    assert poses[1] == pytest.approx(0.0, abs=1e-3) and poses[2] == pytest.approx(0.0, abs=1e-3)
    assert now[1] > 0.02 and poses[3] > 0.02  # the first command acts at the third step
    assert Actuators(GRIP.model_copy(update={"latency_steps": 2})).acting((1.0, 0.0)) == (0.0, 0.0)


def test_a_payload_slows_the_start_and_leaves_the_rest(env):
    go = [(1.5, 0.0)] * 3
    light = _episode(env, GRIP, go)[-1].observation.pose.x
    heavy = _episode(env, GRIP.model_copy(update={"payload": 5.0}), go)[-1].observation.pose.x
    assert heavy < light


def test_the_bearing_sensor_reads_the_offset_and_the_truth_decides_success(env):
    from services.environment.geometry import relative_geometry

    offset = 0.3
    task = GRIP.model_copy(update={"bearing_offset": offset})
    for r in _episode(env, task, [(0.5, 0.0)] * 60):
        o = r.observation
        truth = relative_geometry(o.pose.x, o.pose.y, o.pose.yaw, o.target.x, o.target.y)
        assert math.radians(o.omega_deg - truth.omega_deg) == pytest.approx(offset) and o.d == truth.d
    assert r.success  # straight at the target it arrives, though the reading says it is 17° off


def test_noise_is_drawn_from_the_episode_seed_and_differs_from_the_truth(env):
    noisy = GRIP.model_copy(update={"noise_d": 0.2, "noise_omega": 0.2})
    first = [r.observation.d for r in _episode(env, noisy, [(0.3, 0.0)] * 5, seed=4)]
    again = [r.observation.d for r in _episode(env, noisy, [(0.3, 0.0)] * 5, seed=4)]
    other = [r.observation.d for r in _episode(env, noisy, [(0.3, 0.0)] * 5, seed=5)]
    truth = [
        math.hypot(3.0 - r.observation.pose.x, r.observation.pose.y)
        for r in _episode(env, noisy, [(0.3, 0.0)] * 5, seed=4)
    ]
    assert first == again and first != other
    assert max(abs(a - b) for a, b in zip(first, truth, strict=True)) > 0.05


def test_out_of_sight_the_reading_holds_and_says_so():
    task = GRIP.model_copy(update={"visible_range": 2.0, "dropout_rate": 0.5, "dropout_steps": 3})
    sensors = Sensors(task, np.random.default_rng(0))
    assert sensors.start(5.0, 10.0) == (5.0, 10.0, True)  # located at the start, whatever the range
    assert sensors.read(4.0, 20.0) == (5.0, 10.0, False)  # beyond the range: the last reading, held
    reads = [sensors.read(1.0, float(k)) for k in range(40)]
    visible = [seen for _, _, seen in reads]
    assert 5 < visible.count(False) < 35  # dropouts, each of up to 3 steps
    for k, (_, omega, seen) in enumerate(reads):
        assert (omega == float(k)) == seen  # a fresh reading exactly when in sight
    assert not Sensors.needs_draws(GRIP) and Sensors.needs_draws(task)


def test_a_time_limit_cuts_a_continuous_episode_at_its_step():
    from services.environment.core import RescueEnvCore

    env = LockstepEnv(RescueEnvCore(task=GRIP.model_copy(update={"time_limit": 12})), "tb0")
    try:
        last = _episode(env, env.core.task, [(0.0, 0.0)] * 50)[-1]
        assert last.step == 12 and last.truncation_reason == "step_limit" and not last.success
        assert _episode(env, env.core.task, [(0.0, 0.0)] * 50, max_steps=5)[-1].step == 5  # the lower limit wins
    finally:
        env.core.close()


def test_the_readings_travel_in_the_observation(env):
    rs = _episode(env, GRIP, [(0.5, 0.2)] * 5)
    assert rs[0].observation.odom_linear == 0.0 and rs[0].observation.previous_linear == 0.0
    o = rs[-1].observation
    assert o.previous_linear == 0.5 and o.previous_angular == 0.2
    assert o.odom_linear == pytest.approx(0.5, abs=0.1) and o.odom_angular == pytest.approx(0.2, abs=0.1)
    assert o.target_visible


def test_a_factor_out_of_bounds_is_refused_naming_it_and_its_bound():
    for field, value, bound in (
        ("wheel_gain_left", 0.1, "greater than or equal to 0.3"),
        ("latency_steps", 4, "less than or equal to 3"),
        ("bearing_offset", -1.0, "greater than or equal to -0.6"),
        ("noise_d", 0.9, "less than or equal to 0.5"),
        ("time_limit", 5, "greater than or equal to 10"),
    ):
        with pytest.raises(ValueError, match=f"{field}\n.*{bound}"):
            GRIP.model_copy(update={field: value}).model_validate({**GRIP.model_dump(), field: value})
    with pytest.raises(ValueError, match="descriptor has 2 values, expected 15"):
        TaskSpec(mu1=1.0, mu2=1.0, descriptor=(1.0, 2.0))


def test_the_descriptor_lists_every_factor_in_its_order():
    task = GRIP.model_copy(update={"wheel_gain_right": 0.7, "latency_steps": 2, "time_limit": 80})
    d = dict(zip(("log10_mu1", "log10_mu2"), descriptor(task)[:2], strict=True))
    assert d == {"log10_mu1": 2.0, "log10_mu2": pytest.approx(math.log10(50))}
    full = descriptor(task)
    assert len(full) == 15 and full[5] == 0.7 and full[7] == 2.0 and full[9] == 80.0 and full[12] == 30.0


def test_a_family_episode_runs_again_exactly_from_its_seed(env):
    """Noise, dropouts, latency and a worn wheel all come from the task and the episode's seed: `sarl replay`
    runs a recorded episode of the family again, reading for reading."""
    from sarl.replay import rerun
    from services.agent.rollout import EpisodeTag, rollout
    from services.features import RICH
    from services.policies import GaussianLinearPolicy, user_theta
    from services.world_control.tasks import TaskCatalog

    task = TaskCatalog(family="rescue").get(8)
    assert task.noise_d > 0 and task.latency_steps > 0 and task.dropout_rate > 0
    env.set_task(task)
    policy = GaussianLinearPolicy(user_theta(RICH.name), features=RICH.name)
    traj = rollout(env, policy, np.random.default_rng(3), EpisodeTag(task=8), seed=77)
    assert traj.readings is not None and traj.readings.shape == (traj.horizon + 1, 5)
    assert rerun(traj, task, 77).max_state_error == (0.0, 0.0)


def test_with_an_arrival_turn_rate_a_robot_spinning_past_the_target_has_not_arrived(env):
    """0.3 m from the target and side-on to it: spinning in place (3 rad/s asked, 1.5 applied) faces it in a second,
    which the plain test counts as success; with arrival_turn_rate = 0.5 rad/s it is not, and turning to it
    at 0.3 rad/s still succeeds. Without the field the paper's test is unchanged."""
    near = {"start": {"x": 0.3, "y": 0.0, "yaw": math.pi / 2}, "target": {"x": 0.0, "y": 0.0}}
    settled = GRIP.model_copy(update={"arrival_turn_rate": 0.5})

    def run(task, w, steps):
        env.set_task(task)
        r = env.reset(ResetRequest.model_validate({"episode": 0, "seed": 1, **near}))
        for k in range(steps):
            r = env.step(Action(episode=0, step=k, linear=0.0, angular=w))
            if r.terminated or r.truncated:
                return r, k + 1
        return r, steps

    spun, k = run(GRIP, 3.0, 20)
    assert spun.terminated and spun.success and k <= 12  # (the robot turns at most 1.5 rad/s)
    spun, _ = run(settled, 3.0, 20)
    assert not spun.success
    turned, _ = run(settled, 0.3, 80)
    assert turned.success
    with pytest.raises(ValueError, match="arrival_turn_rate"):
        TaskSpec(mu1=1.0, mu2=1.0, arrival_turn_rate=0.0)
