"""REINFORCE: the estimator against finite differences, the grid search, and learning on the robot."""

from __future__ import annotations

import numpy as np
import pytest

from services.learner.gaussian_pg import PGConfig
from services.learner.grid_search import PAPER_GRID, grid_search
from services.learner.reinforce import gradient_from_features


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
