"""The environment core on real pybullet: determinism, episode rules, actions, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.environment.config import EnvConfig
from services.environment.core import RescueEnvCore
from services.world_control.tasks import paper_task


def _rollout(core: RescueEnvCore, seed: int, actions: np.ndarray):
    o = core.reset(np.random.default_rng(seed), max_steps=len(actions) + 1)
    poses = [(o.x, o.y, o.yaw)]
    for a in actions:
        o = core.step(*a)
        poses.append((o.x, o.y, o.yaw))
        if o.terminated or o.truncated:
            break
    return np.array(poses)


def test_same_seed_task_and_actions_give_identical_trajectory(core):
    actions = np.random.default_rng(3).uniform(-1.5, 1.5, size=(60, 2))
    first = _rollout(core, 11, actions)
    _rollout(core, 99, actions[::-1])  # a different episode in between must leave no trace
    second = _rollout(core, 11, actions)
    assert first.shape == second.shape and np.array_equal(first, second)  # bit-identical
    other = RescueEnvCore(EnvConfig(), paper_task(1))  # a fresh client as well
    try:
        assert np.array_equal(_rollout(other, 11, actions), first)
    finally:
        other.close()


def test_different_seeds_draw_different_starts(core, rng):
    a = core.reset(np.random.default_rng(1))
    b = core.reset(np.random.default_rng(2))
    assert (a.x, a.y, a.target) != (b.x, b.y, b.target)
    for _ in range(50):
        o = core.reset(rng)
        assert 1.5 - 0.05 <= o.geometry.d <= 3.0 + 0.05  # start 1.5-3 m from the target (settling moves it mm)
        assert max(abs(o.x), abs(o.y), abs(o.target[0]), abs(o.target[1])) <= 4.5 + 0.01


def test_step_before_reset_is_a_clear_error(core):
    with pytest.raises(RuntimeError, match="reset"):
        core.step(0.1, 0.0)
    with pytest.raises(RuntimeError, match="reset"):
        core.step_discrete(0)


def test_nan_actions_are_rejected_and_out_of_range_clipped(core, rng):
    core.reset(rng)
    with pytest.raises(ValueError, match="finite"):
        core.step(math.nan, 0.0)
    o = core.step(7.0, -3.0)
    assert o.applied == (1.5, -1.5)
    assert o.reward == pytest.approx(-0.75)  # -0.5 |v_l| with v_l after clipping


def test_rates_default_and_configurable(rng):
    for physics_hz, control_hz in ((240, 10), (120, 20)):
        env = RescueEnvCore(EnvConfig(physics_hz=physics_hz, control_hz=control_hz), paper_task(1))
        try:
            assert env.sim.substeps == physics_hz // control_hz
            env.reset(rng)
            o = None
            for _ in range(5):
                o = env.step(0.5, 0.0)
            assert o.sim_time == pytest.approx(5 / control_hz)
            assert o.distance_driven == pytest.approx(0.5 * 5 / control_hz, rel=0.35)
        finally:
            env.close()


def test_bad_config_fails_fast_naming_the_field():
    with pytest.raises(ValueError, match="physics_hz"):
        EnvConfig(physics_hz=240, control_hz=7)
    with pytest.raises(ValueError, match="motor_force"):
        EnvConfig(motor_force=-1)
    with pytest.raises(ValueError, match="reward_reading"):
        EnvConfig(reward_reading="loose")
    with pytest.raises(ValueError, match="start_distance"):
        EnvConfig(start_distance=(3.0, 1.0))


def test_reaching_the_target_terminates_with_the_success_reward(core):
    o = core.reset(np.random.default_rng(0), start=(0.0, 0.0, 0.0), target=(1.5, 0.0))
    total = 0.0
    while not (o.terminated or o.truncated):
        o = core.step(0.8 * o.geometry.d, 2.0 * math.radians(o.geometry.omega_deg))
        total += o.reward
    assert o.terminated and not o.truncated and o.success
    assert o.reward == 100.0 and o.geometry.d < 0.55
    with pytest.raises(RuntimeError, match="ended"):
        core.step(0.0, 0.0)


def test_step_limit_truncates(core):
    o = core.reset(np.random.default_rng(0), start=(0.0, 0.0, 0.0), target=(2.0, 0.0), max_steps=3)
    for _ in range(3):
        o = core.step(0.0, 0.0)
    assert o.truncated and not o.terminated and o.truncation_reason == "step_limit" and o.step == 3


def test_leaving_the_arena_truncates(core):
    o = core.reset(np.random.default_rng(0), start=(4.3, 0.0, 0.0), target=(2.5, 0.0))
    steps = 0
    while not (o.terminated or o.truncated):
        o = core.step(1.5, 0.0)  # drive away from the target, out of the 5 m arena
        steps += 1
    assert o.truncation_reason == "left_arena" and o.x > 5.0 and steps < 20


def test_discrete_actions_use_configured_magnitudes_and_hold(rng):
    config = EnvConfig(discrete_hold=3)
    env = RescueEnvCore(config, paper_task(1))
    try:
        o = env.reset(np.random.default_rng(0), mode="discrete", start=(0.0, 0.0, 0.0), target=(3.0, 3.0))
        o = env.step_discrete(0)  # Forward 0.5 m/s for 3 ticks
        assert o.sim_time == pytest.approx(0.3) and o.applied == (0.5, 0.0)
        assert o.x == pytest.approx(0.15, abs=0.05) and abs(o.yaw) < 0.02
        yaw0 = o.yaw
        o = env.step_discrete(1)  # Left: +1 rad/s for 0.3 s
        assert o.yaw - yaw0 == pytest.approx(0.3, abs=0.06)
        assert o.reward == -1.0
        with pytest.raises(ValueError, match="discrete action"):
            env.step_discrete(3)
        with pytest.raises(RuntimeError, match="discrete"):
            env.step(0.1, 0.1)
    finally:
        env.close()


def test_discrete_episode_reaches_target_with_q_reward(core):
    o = core.reset(np.random.default_rng(0), mode="discrete", start=(0.0, 0.0, 0.0), target=(2.0, 0.3))
    while not (o.terminated or o.truncated):
        w = o.geometry.omega_deg
        o = core.step_discrete(0 if abs(w) < 15 else (1 if w > 0 else 2))
    assert o.terminated and o.reward == 100.0 and o.bins[0] == 0


def test_bins_match_continuous_state(core, rng):
    o = core.reset(rng)
    d_bin, omega_bin, beta_bin, zeta_bin = o.bins
    assert d_bin == min(math.floor(o.geometry.d + 0.5), 7)
    assert omega_bin == math.floor(o.geometry.omega_deg / 12 + 0.5) % 30
    assert zeta_bin == math.floor(math.degrees(o.yaw) % 360 / 12 + 0.5) % 30
    msg = o.as_message("tb0", 3, 1)
    assert msg.observation.d_bin == d_bin and msg.observation.beta_bin == beta_bin and msg.episode == 3


def test_literal_reading_is_switchable(rng):
    env = RescueEnvCore(EnvConfig(reward_reading="literal"), paper_task(1))
    try:
        o = env.reset(np.random.default_rng(0), start=(0.0, 0.0, 0.0), target=(0.3, -0.01))
        # d < 0.55 and ω ≈ -2° (358° on [0, 360)): success under the signed reading, not the literal one
        assert not o.success
    finally:
        env.close()
    env = RescueEnvCore(EnvConfig(), paper_task(1))
    try:
        assert env.reset(np.random.default_rng(0), start=(0.0, 0.0, 0.0), target=(0.3, -0.01)).success
    finally:
        env.close()


def test_fixed_start_outside_arena_is_rejected(core, rng):
    with pytest.raises(ValueError, match="outside the arena"):
        core.reset(rng, start=(9.0, 0.0, 0.0))
