"""REINFORCE: the estimator against finite differences, the grid search, and learning on the robot."""

from __future__ import annotations

import numpy as np
import pytest

from services.agent.rollout import run_continuous
from services.environment.config import EnvConfig
from services.environment.core import RescueEnvCore
from services.learner.features import THETA_USER, phi
from services.learner.grid_search import PAPER_GRID, grid_search
from services.learner.reinforce import (
    GaussianPolicy,
    Reinforce,
    ReinforceConfig,
    fit_to_demonstrations,
    gradient_from_features,
)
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


def test_cloning_recovers_the_user_policy():
    rng = np.random.default_rng(1)
    states = np.column_stack([rng.uniform(0, 3, 500), rng.uniform(-180, 180, 500)])
    actions = phi(states) @ THETA_USER.T + 0.01 * rng.standard_normal((500, 2))
    assert np.allclose(fit_to_demonstrations(states, actions), THETA_USER, atol=0.01)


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
        ReinforceConfig(gamma=0.0)
    with pytest.raises(ValueError, match="batch_size"):
        ReinforceConfig(batch_size=1)


def test_reinforce_reaches_80_percent_on_the_skidding_task():
    """Paper task 3, (10, 0.1): π_u (v = 0.5 d cos ω) skids past the target most of the time. After 20
    episodes following π_u (the paper's Table 2 schedule, cloned into θ), REINFORCE must reach 80%."""
    core = RescueEnvCore(EnvConfig(), paper_task(3))
    learner = Reinforce()
    rng, env_rng = np.random.default_rng(0), np.random.default_rng(1)
    try:
        user = GaussianPolicy(THETA_USER, np.array(learner.config.sigma_init))
        for _ in range(20):
            r = run_continuous(core, lambda s: user.sample(s, rng), env_rng, 3)
            learner.observe(3, r.states, r.actions, r.rewards, from_user=True)
        successes = []
        for _ in range(300):
            policy = learner.policy(3)
            r = run_continuous(core, lambda s, p=policy: p.sample(s, rng), env_rng, 3)
            learner.observe(3, r.states, r.actions, r.rewards)
            successes.append(r.success)
    finally:
        core.close()
    assert np.mean(successes[:50]) < 0.5  # it really started poor
    assert np.mean(successes[-50:]) >= 0.8
    assert learner.updates[3] == 15
