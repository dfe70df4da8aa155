"""REINFORCE: the estimator against finite differences, the grid search, and learning on the robot."""

from __future__ import annotations

import numpy as np
import pytest

from services.agent.curriculum import Curriculum, Stage
from services.agent.runner import AgentRunner, InProcessLearner
from services.learner.gaussian_pg import PGConfig
from services.learner.grid_search import PAPER_GRID, grid_search
from services.learner.reinforce import Reinforce, gradient_from_features
from services.policies import THETA_USER
from services.world_control.tasks import paper_task


def test_gradient_matches_finite_differences_on_1d_linear_quadratic():
    """One-step LQ problem: x ~ N(0, 1), a ~ N(θ x, σ²), reward -(a - k x)².
    J(θ) = -((θ - k)² + σ²) exactly, so finite differences of J give the true gradient."""
    rng = np.random.default_rng(0)
    k, sigma, theta = 1.5, 0.5, 0.4
    n = 200_000
    x = rng.standard_normal(n)
    a = theta * x + sigma * rng.standard_normal(n)
    returns = -((a - k * x) ** 2)
    g, g_rho = gradient_from_features(
        np.array([[theta]]), np.array([sigma]), list(x.reshape(n, 1, 1)), list(a.reshape(n, 1, 1)), returns
    )

    def J(th, sg):
        return -((th - k) ** 2 + sg**2)

    eps = 1e-5
    fd_theta = (J(theta + eps, sigma) - J(theta - eps, sigma)) / (2 * eps)
    fd_rho = (J(theta, sigma * np.exp(eps)) - J(theta, sigma * np.exp(-eps))) / (2 * eps)
    assert g[0, 0] == pytest.approx(fd_theta, rel=0.03)
    assert g_rho[0] == pytest.approx(fd_rho, rel=0.05)


def test_grid_search_covers_U_by_U_and_picks_the_best():
    seen = []

    def evaluate(pair):
        seen.append(pair)
        return -abs(np.log10(pair[0]) + 5) - abs(np.log10(pair[1]) + 6)

    best, scores = grid_search(evaluate)
    assert len(seen) == len(scores) == len(PAPER_GRID) ** 2
    assert best == (1e-5, 1e-6)


def test_config_is_validated():
    with pytest.raises(ValueError, match="gamma"):
        PGConfig(gamma=0.0)
    with pytest.raises(ValueError, match="batch_size"):
        PGConfig(batch_size=1)


def test_the_paper_schedule_clones_pi_u_then_steps_theta_through_the_agent_loop(env):
    """Paper task 3, (10, 0.1), with the Table 2 schedule: 20 episodes following π_u are cloned into θ,
    then every `batch_size` (10) learned episodes make one REINFORCE step. The episodes run through the
    agent's own loop and reach the learner through `consume`, as in the service. (Whether the steps help
    is measured by `sarl bench learn`, on held-out evaluation starts.)"""
    learner = Reinforce()
    curriculum = Curriculum(
        stages=(Stage(tasks=(3,), episodes_per_task=80, policy="mix", user_episodes=20),),
        default_algorithm="reinforce",
    )
    trajectories, thetas = [], []

    class RecordingLearner(InProcessLearner):  # θ after every trajectory it takes
        def send(self, t):
            trajectories.append(t)
            learner.consume(t)
            thetas.append(learner.policy(3).theta.copy())

    runner = AgentRunner(env, curriculum, RecordingLearner(learner), lambda i: env.set_task(paper_task(i)))
    assert runner.run() == 80
    sources = [t.policy_source for t in trajectories]
    assert sources == ["user"] * 20 + ["learned"] * 60
    assert np.allclose(thetas[19], THETA_USER, atol=0.05)  # π_u cloned from its own noisy episodes
    assert learner.tasks.updates[3] == 60 // learner.config.batch_size and not np.allclose(thetas[-1], thetas[19])
    moved = [i for i in range(20, 80) if not np.array_equal(thetas[i], thetas[i - 1])]
    assert moved == list(range(29, 80, learner.config.batch_size))  # θ moves once per full batch
