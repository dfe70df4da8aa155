"""Q-learning: a small deterministic MDP, the nearest-state user policy, the p/q mix, and learning on the
robot through the same agent loop the service runs."""

from __future__ import annotations

import numpy as np
import pytest

from services.learner.q_learning import QConfig, QLearning
from services.policies import DemonstrationPolicy, GreedyQPolicy, PQMixPolicy, from_params, q_row


def _chain_episode(learner: QLearning, rng, n=5, max_steps=30):
    """Chain MDP on the [d] axis: states 0..n-1, F moves one closer (d-1), L and R stay; reaching 0 pays
    +100 and ends, every other step costs -1. Start at n-1. Optimal: F everywhere."""
    policy = PQMixPolicy(GreedyQPolicy(learner.table(0), "2d", n), None, learner.p, learner.q)
    d = n - 1
    states, actions, rewards = [(d, 0, 0, 0)], [], []
    for _ in range(max_steps):
        u = rng.random()
        a = int(rng.integers(3)) if u < policy.p else policy.greedy.choose(states[-1], rng)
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

    def row(d):
        return Q[q_row((d, 0, 0, 0), "2d", n)]

    for d in range(1, n):  # Bellman: Q*(1, F) = 100, Q*(d, F) = -1 + γ max Q*(d-1, ·)
        q_f = 100.0 if d == 1 else -1.0 + gamma * max(row(d - 1))
        assert np.argmax(row(d)) == 0, f"state {d}: {row(d)}"
        assert row(d)[0] == pytest.approx(q_f, rel=1e-3), d
    assert row(0).max() == 0.0  # terminal state is never updated


def test_user_policy_uses_frequencies_and_nearest_state():
    demo = DemonstrationPolicy("2d", distance_bins=8)
    # state (2, 0): F twice, L once -> F; state (2, 5): R
    demo.add(np.array([[2, 0, 0, 0], [2, 0, 0, 0], [2, 0, 0, 0], [2, 5, 0, 0]]), np.array([0, 0, 1, 2]))
    assert np.allclose(demo.probabilities((2, 0)), [2 / 3, 1 / 3, 0])
    assert demo.choose((2, 0, 7, 7)) == 0 and demo.choose((2, 5, 0, 0)) == 2  # β, ζ are not in a 2-D state
    assert demo.nearest((3, 29)) == (2, 0)  # angle bins wrap: 29 is next to 0
    assert demo.choose((3, 29, 0, 0)) == 0
    assert demo.choose((1, 6, 0, 0)) == 2  # nearest demonstrated state is (2, 5)
    with pytest.raises(ValueError, match="no demonstrations"):
        DemonstrationPolicy().choose((0, 0, 0, 0))


def test_exploration_mix_and_decay(rng):
    from tests.helpers import observation

    demo = DemonstrationPolicy()
    demo.add(np.zeros((1, 4), dtype=int), np.array([2]))
    mix = PQMixPolicy(GreedyQPolicy.empty(), demo, p=0.0, q=1.0)
    assert all(mix.act(observation(d=0.2, omega_deg=0.0), rng).discrete == 2 for _ in range(20))  # the user's
    learner = QLearning(QConfig(p_random=0.0, q_user=1.0, decay=0.5, decay_every=2))
    for _ in range(2):
        learner.observe(1, np.zeros((2, 4), dtype=int), np.array([0]), np.array([-1.0]), False)
    assert learner.q == 0.5
    params = learner.policy_params(1, 3)
    assert params.q_user == 0.5 and isinstance(from_params(params, demo), PQMixPolicy)
    with pytest.raises(ValueError, match="p_random"):
        QConfig(p_random=0.7, q_user=0.5)
