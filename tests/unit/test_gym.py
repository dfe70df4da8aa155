"""Gymnasium registration, check_env and seeded determinism."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import services.environment as environment


@pytest.mark.parametrize(
    "env_id,kwargs",
    [
        (environment.CONTINUOUS_ID, {}),
        (environment.DISCRETE_ID, {}),
        (environment.DISCRETE_ID, {"state": "3d"}),
        (environment.FAMILY_ID, {}),
    ],
)
def test_check_env_passes(env_id, kwargs):
    env = gym.make(env_id, **kwargs)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # any checker warning fails the test, except:
            warnings.filterwarnings("ignore", message=".*normalized space.*")  # raw ±1.5 kept on purpose
            check_env(env.unwrapped)
    finally:
        env.close()


def test_registered_on_import():
    assert {environment.CONTINUOUS_ID, environment.DISCRETE_ID, environment.FAMILY_ID} <= set(gym.registry)


def test_the_family_env_draws_a_task_per_seed_and_observes_the_readings():
    env = gym.make(environment.FAMILY_ID, family_size=20)
    try:
        first = [env.reset(seed=s)[1]["task_index"] for s in range(8)]
        again = [env.reset(seed=s)[1]["task_index"] for s in range(8)]
        assert first == again and len(set(first)) > 2 and all(6 <= i < 26 for i in first)
        obs, info = env.reset(seed=3, options={"task": 9})
        assert info["task_index"] == 9 and obs.shape == (7,) and obs[6] == 1.0  # in sight at the start
        assert env.unwrapped.core.task.bearing_offset != 0.0  # a family task, factors and all
        omega_read, omega_true = obs[1], info["omega_deg"]
        assert abs(omega_read - omega_true) > 5.0  # the offset bearing reads ω off the truth
        obs, *_ = env.step(np.array([0.4, 0.1], dtype=np.float32))
        assert obs[4:6].tolist() == pytest.approx([0.4, 0.1]) and env.observation_space.contains(obs)
    finally:
        env.close()


def test_spaces():
    env = gym.make(environment.CONTINUOUS_ID)
    assert env.action_space.shape == (2,) and env.action_space.high[0] == pytest.approx(1.5)
    assert env.observation_space.low[1] == -180.0
    env.close()
    env = gym.make(environment.DISCRETE_ID, state="3d")
    assert env.action_space.n == 3 and list(env.observation_space.nvec) == [8, 30, 30]
    env.close()


def test_seeded_episodes_repeat_and_options_select_the_task():
    env = gym.make(environment.CONTINUOUS_ID)
    try:
        runs = []
        for _ in range(2):
            obs, info = env.reset(seed=5, options={"task": 4})
            trace = [obs]
            for _ in range(15):
                obs, _reward, _terminated, _truncated, info = env.step(np.array([1.0, 0.5], dtype=np.float32))
                trace.append(obs)
            runs.append(np.array(trace))
        assert info["task_index"] == 4
        assert np.array_equal(runs[0], runs[1])
        obs3, _ = env.reset(seed=5, options={"task": 1})
        for _ in range(15):
            obs3 = env.step(np.array([1.0, 0.5], dtype=np.float32))[0]
        assert not np.array_equal(obs3, runs[0][-1])  # different ground, different motion
        with pytest.raises(ValueError, match="unknown reset options"):
            env.reset(options={"friction": 3})
    finally:
        env.close()


def test_bad_action_shape_and_nan():
    env = gym.make(environment.CONTINUOUS_ID).unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match="2 components"):
        env.step(np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0.0]))
    env.close()


def test_normalized_spaces_pass_check_env_without_any_warning_and_map_onto_the_robot():
    env = gym.make(environment.CONTINUOUS_ID, normalize=True, config={"reward": "progress"})
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # nothing filtered: no warning at all
            check_env(env.unwrapped)
        raw = env.unwrapped
        obs, info = env.reset(seed=3)
        assert env.observation_space.contains(obs) and env.action_space.high[0] == 1.0
        assert obs[0] == pytest.approx(2 * info["d"] / raw.d_max - 1, abs=1e-6)
        assert obs[1] == pytest.approx(info["omega_deg"] / 180, abs=1e-6)
        _, reward, *_ = env.step(np.array([1.0, -1.0], np.float32))
        assert raw.core.last.applied == pytest.approx((1.5, -1.5))  # full scale is the robot's clip
        assert reward != pytest.approx(-0.75)  # the progress term is there (the paper's alone: -0.5 * 1.5)
    finally:
        env.close()
