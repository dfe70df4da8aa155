"""PG-ELLA's learner options for its weak points (docs/pgella.md, "Warm starts"): the spread warm start,
L frozen after N tasks, and that both survive a checkpoint. Pure numpy: sessions of synthetic episodes."""

from __future__ import annotations

import numpy as np
import pytest

from services.learner.gaussian_pg import PGConfig
from services.learner.pg_ella import PGELLAConfig, PGELLALearner, to_vec


def _episodes(rng, theta: np.ndarray, n: int, good: np.ndarray):
    """n episodes of 10 steps whose return is higher the closer the actions are to `good`'s."""
    out = []
    for _ in range(n):
        states = np.column_stack((rng.uniform(0.5, 3.0, 11), rng.uniform(-90, 90, 11)))
        d, w = states[:-1, 0], np.radians(states[:-1, 1])
        phi = np.column_stack((d * np.cos(w), w))
        actions = phi @ theta.T + rng.normal(0, 0.3, (10, 2))
        rewards = -np.sum((actions - phi @ good.T) ** 2, axis=1)
        out.append((states, actions, rewards))
    return out


def _train(learner, task, rng, good, sessions):
    for _ in range(sessions * learner.config.pg.batch_size):
        theta = learner.acting_policy(task).theta
        learner.observe(task, *_episodes(rng, theta, 1, good)[0])


def _learner(**options) -> PGELLALearner:
    return PGELLALearner(PGELLAConfig(k=2, pg=PGConfig(initial="user", batch_size=4), **options))


def test_spread_warm_start_keeps_the_step_direction_in_code_space_and_makes_it_one_task_spread_long():
    """Both options see the same exploratory session (same draws); `step` encodes mean + one base step,
    `spread` moves the code in the same direction to Mahalanobis distance 1 under the observed codes."""
    goods = [np.array([[0.2 + 0.2 * t, 0.0], [0.0, 2.0 + t]]) for t in range(4)]
    moves, lengths = {}, {}
    for option in ("step", "spread"):
        learner, rng = _learner(warm_start=option), np.random.default_rng(1)
        for t, good in enumerate(goods[:3]):
            _train(learner, t, rng, good, 3)
        _train(learner, 9, rng, goods[3], 1)  # the new task's exploratory session
        codes = np.array([m.s for m in learner.model.tasks.values()])
        s = np.linalg.lstsq(learner.model.L, to_vec(learner.acting_policy(9).theta), rcond=None)[0]
        moves[option] = s - codes.mean(axis=0)
        spread = np.cov(codes.T) + 1e-9 * np.eye(2)
        lengths[option] = float(np.sqrt(moves[option] @ np.linalg.solve(spread, moves[option])))
    cosine = moves["step"] @ moves["spread"] / np.linalg.norm(moves["step"]) / np.linalg.norm(moves["spread"])
    assert cosine == pytest.approx(1.0, abs=1e-4)
    assert lengths["spread"] == pytest.approx(1.0, rel=1e-3)
    assert abs(lengths["step"] - 1.0) > 0.05
    with pytest.raises(ValueError, match="warm_start"):
        PGELLAConfig(warm_start="leap")


def test_observe_tasks_freezes_L_and_later_tasks_are_encoded_only():
    rng = np.random.default_rng(2)
    learner = _learner(observe_tasks=2)
    for t in range(2):
        _train(learner, t, rng, np.array([[0.3, 0.0], [0.0, 2.5]]), 2)
    frozen = learner.model.L.copy()
    _train(learner, 5, rng, np.array([[0.1, 0.0], [0.0, 4.0]]), 3)
    assert np.array_equal(learner.model.L, frozen) and learner.model.T == 2
    assert 5 in learner.encoded and 5 in learner.modelled_tasks()
    assert np.allclose(learner.theta(5).reshape(-1), frozen @ learner.encoded[5])
    restored = PGELLALearner.from_state(*learner.state_dict())
    assert np.array_equal(restored.encoded[5], learner.encoded[5])
    assert restored.config.observe_tasks == 2
    assert (
        PGELLAConfig.from_dict({"warm_start": "spread", "seeding": "residual", "observe_tasks": 3}).observe_tasks == 3
    )
    with pytest.raises(ValueError, match="unknown PG-ELLA setting"):
        PGELLAConfig.from_dict({"warmstart": "spread"})
