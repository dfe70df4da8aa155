"""Q-learning: a small deterministic MDP, the nearest-state user policy, and learning on the robot."""

from __future__ import annotations

import numpy as np
import pytest

from services.agent.rollout import run_discrete
from services.environment.config import EnvConfig
from services.environment.core import RescueEnvCore
from services.learner.q_learning import DemonstrationPolicy, QConfig, QLearning
from services.world_control.tasks import paper_task


def _chain_episode(learner: QLearning, rng, n=5, max_steps=30):
    """Chain MDP on the [d] axis: states 0..n-1, F moves one closer (d-1), L and R stay; reaching 0 pays
    +100 and ends, every other step costs -1. Start at n-1. Optimal: F everywhere."""
    d = n - 1
    states, actions, rewards = [(d, 0, 0, 0)], [], []
    for _ in range(max_steps):
        a = learner.act(0, states[-1], rng)
        d = d - 1 if a == 0 else d
        actions.append(a)
        rewards.append(100.0 if d == 0 else -1.0)
        states.append((d, 0, 0, 0))
        if d == 0:
            break
    learner.observe(0, np.array(states), np.array(actions), np.array(rewards), terminated=d == 0)


def test_converges_to_the_optimal_policy_of_a_chain():
    n = 5
    learner = QLearning(QConfig(distance_bins=n, p_random=1.0, q_user=0.0, alpha=0.5))
    rng = np.random.default_rng(0)
    for _ in range(400):
        _chain_episode(learner, rng, n)
    Q = learner.table(0)
    gamma = 0.9
    for d in range(1, n):  # Bellman: Q*(1, F) = 100, Q*(d, F) = -1 + γ max Q*(d-1, ·)
        q_f = 100.0 if d == 1 else -1.0 + gamma * max(Q[learner.index((d - 1, 0, 0, 0))])
        row = Q[learner.index((d, 0, 0, 0))]
        assert np.argmax(row) == 0, f"state {d}: {row}"
        assert row[0] == pytest.approx(q_f, rel=1e-3), d
    assert learner.table(0)[learner.index((0, 0, 0, 0))].max() == 0.0  # terminal state is never updated


def test_user_policy_uses_frequencies_and_nearest_state():
    demo = DemonstrationPolicy("2d", distance_bins=8)
    # state (2, 0): F twice, L once -> F; state (2, 5): R
    demo.add(np.array([[2, 0, 0, 0], [2, 0, 0, 0], [2, 0, 0, 0], [2, 5, 0, 0]]), np.array([0, 0, 1, 2]))
    assert np.allclose(demo.probabilities((2, 0)), [2 / 3, 1 / 3, 0])
    assert demo.act((2, 0)) == 0 and demo.act((2, 5)) == 2
    assert demo.nearest((3, 29)) == (2, 0)  # angle bins wrap: 29 is next to 0
    assert demo.act((3, 29)) == 0
    assert demo.act((1, 6)) == 2  # nearest demonstrated state is (2, 5)
    with pytest.raises(ValueError, match="no demonstrations"):
        DemonstrationPolicy().act((0, 0))


def test_exploration_mix_and_decay():
    demo = DemonstrationPolicy()
    demo.add(np.zeros((1, 4), dtype=int), np.array([2]))
    learner = QLearning(QConfig(p_random=0.0, q_user=1.0, decay=0.5, decay_every=2), demo)
    rng = np.random.default_rng(0)
    assert all(learner.act(1, (0, 0, 0, 0), rng) == 2 for _ in range(20))  # q = 1: always the user's action
    for _ in range(2):
        learner.observe(1, np.zeros((2, 4), dtype=int), np.array([0]), np.array([-1.0]), False)
    assert learner.q == 0.5
    with pytest.raises(ValueError, match="p_random"):
        QConfig(p_random=0.7, q_user=0.5)


def test_success_rate_rises_on_the_robot():
    core = RescueEnvCore(EnvConfig(), paper_task(1))
    learner = QLearning(QConfig(p_random=0.2, q_user=0.0))
    rng, env_rng = np.random.default_rng(0), np.random.default_rng(1)
    successes = []
    try:
        for _ in range(160):
            r = run_discrete(core, lambda b: learner.act(1, b, rng), env_rng, 1)
            learner.observe(1, r.discrete_states, r.action_indices, r.rewards, r.terminated)
            successes.append(r.success)
    finally:
        core.close()
    assert np.mean(successes[-50:]) > np.mean(successes[:50]) + 0.25
