"""eNAC and the step-size rules: the mechanisms behind "steps that do not depend on the reward's or the
features' scale", without a simulator."""

from __future__ import annotations

import numpy as np
import pytest

from services.learner import enac, reinforce
from services.learner.gaussian_pg import PGConfig
from services.learner.reinforce import score
from services.learner.step_size import StepRule, fisher_form, step_scale
from services.policies import GaussianLinearPolicy, phi


def _batch(rng, policy, n=30, horizon=15, reward=None):
    """Trajectories of `policy` over random (d, ω) states; reward(ψ_θ, ψ_ρ) -> per-step rewards."""
    batch = []
    for _ in range(n):
        states = np.column_stack([rng.uniform(0.3, 3.0, horizon + 1), rng.uniform(-180, 180, horizon + 1)])
        features = phi(states[:horizon])
        actions = features @ policy.theta.T + policy.sigma * rng.standard_normal((horizon, 2))
        rewards = np.zeros(horizon) if reward is None else reward(*score(policy.theta, policy.sigma, features, actions))
        batch.append((states, actions, rewards))
    return batch


def test_enac_regression_recovers_the_natural_gradient_exactly():
    """If every return is ψ_iᵀ w* + J, the eNAC regression (eq. N2) must return w* and J."""
    rng = np.random.default_rng(0)
    policy = GaussianLinearPolicy(np.array([[0.4, 0.1], [0.2, 1.5]]), np.array([0.2, 0.4]))
    w_star = rng.normal(size=(2, 2))
    w_rho_star = rng.normal(size=2)

    def reward(psi_theta, psi_rho):
        total = float(np.sum(psi_theta * w_star) + psi_rho @ w_rho_star + 7.0)
        return np.r_[total, np.zeros(14)]  # the whole return on the first step

    config = PGConfig(ridge=0.0, learn_sigma=True, mirror=False)
    w, w_rho, J = enac.natural_gradient(policy, _batch(rng, policy, reward=reward), config)
    np.testing.assert_allclose(w, w_star, atol=1e-8)
    np.testing.assert_allclose(w_rho, w_rho_star, atol=1e-8)
    assert pytest.approx(7.0, abs=1e-8) == J


@pytest.mark.parametrize("update", [enac.update, reinforce.update], ids=["enac", "reinforce"])
def test_kl_rule_makes_the_step_independent_of_the_reward_scale(update):
    rng = np.random.default_rng(1)
    policy = GaussianLinearPolicy(np.array([[0.5, 0.0], [0.0, 2.0]]), np.array([0.15, 0.3]))
    batch = _batch(rng, policy, reward=lambda psi, _: np.full(15, psi[0, 0] + 0.3 * psi[1, 1]) / 15)
    scaled = [(s, a, 1000.0 * r) for s, a, r in batch]
    config = PGConfig(step_rule="kl", epsilon=0.1, learn_sigma=False)
    a, b = update(policy, batch, config), update(policy, scaled, config)
    assert not np.allclose(a.theta, policy.theta)
    np.testing.assert_allclose(a.theta, b.theta, rtol=1e-9, atol=1e-12)
    # the paper's fixed rule does depend on it (for REINFORCE linearly, before the cap)
    fixed = PGConfig(step_rule="fixed", alpha=(1e-6, 1e-6), learn_sigma=False)
    assert not np.allclose(update(policy, batch, fixed).theta, update(policy, scaled, fixed).theta)


def test_kl_step_moves_the_policy_by_epsilon():
    rng = np.random.default_rng(2)
    sigma = np.array([0.15, 0.3])
    features = [phi(np.column_stack([rng.uniform(0.3, 3, 20), rng.uniform(-180, 180, 20)])) for _ in range(5)]
    direction = rng.normal(size=(2, 2))
    eta = step_scale(StepRule("kl", epsilon=0.05), direction, sigma, features)
    # ½ (ηΔ)ᵀ F (ηΔ) is the mean per-step KL of the step (eq. S1)
    assert 0.5 * fisher_form(eta * direction, sigma, features) == pytest.approx(0.05, rel=1e-9)
    assert step_scale(StepRule("kl"), np.zeros((2, 2)), sigma, features).max() == 0.0  # no signal, no step


def test_enac_is_invariant_to_rescaling_a_feature():
    """Natural gradient: the policy a step reaches does not depend on the parameterization. Scaling the
    ω feature by c is θ_ω -> θ_ω / c; the new policy's mean actions must be the same."""
    rng = np.random.default_rng(3)
    policy = GaussianLinearPolicy(np.array([[0.3, 0.1], [-0.1, 1.0]]), np.array([0.2, 0.3]))
    batch = _batch(rng, policy, reward=lambda psi, _: np.full(15, psi[0, 1] - psi[1, 0]))
    config = PGConfig(learn_sigma=False, ridge=0.0, mirror=False, start_baseline=False)
    w, _, _ = enac.natural_gradient(policy, batch, config)
    c = 10.0
    psi = [score(policy.theta, policy.sigma, phi(s[:15]), a) for s, a, _ in batch]
    # the same regression in the rescaled parameterization θ' = θ D⁻¹, φ' = D φ, D = diag(1, c)
    D = np.diag([1.0, c])
    psi_scaled = np.array([np.r_[(p[0] @ D).ravel(), 1.0] for p in psi])  # ψ' = ψ D
    returns = np.array([r.sum() for _, _, r in batch])
    w_scaled = np.linalg.lstsq(psi_scaled, returns, rcond=None)[0][:4].reshape(2, 2)
    np.testing.assert_allclose(w_scaled @ D, w, rtol=1e-6, atol=1e-9)  # the same change of the mean action


def test_config_errors_name_the_field_and_the_choices():
    with pytest.raises(ValueError, match="step rule must be one of fixed, kl"):
        PGConfig(step_rule="adam")
    with pytest.raises(ValueError, match="epsilon"):
        PGConfig(epsilon=0.0)
    with pytest.raises(ValueError, match="initial must be one of zero, user"):
        PGConfig(initial="random")
    with pytest.raises(ValueError, match="unknown policy-gradient setting"):
        PGConfig.from_dict({"learning_rate": 1.0})


def test_epsilon_shrinks_with_each_update_of_a_task():
    """ε/√(1 + k) at a task's k-th update (eq. S2): on a plateau, where the gradient is noise, the
    fixed-KL step would otherwise random-walk θ at full size."""
    config = PGConfig(epsilon=0.08)
    assert [round(config.at_update(k).epsilon, 6) for k in (0, 1, 3)] == [0.08, round(0.08 / 2**0.5, 6), 0.04]
    assert PGConfig(epsilon=0.08, epsilon_decay=False).at_update(5).epsilon == 0.08
    rng = np.random.default_rng(4)
    learner = enac.ENAC(PGConfig(batch_size=8, epsilon=0.08))
    kls = []
    for _ in range(3):
        before = learner.policy(1)
        batch = _batch(rng, before, n=8, reward=lambda psi, _: np.full(15, psi[0, 0] - psi[1, 1]) / 15)
        for states, actions, rewards in batch:
            learner.observe(1, states, actions, rewards)
        after = learner.policy(1)
        features = [phi(s[:15]) for s, _, _ in batch]
        kls.append(0.5 * fisher_form(after.theta - before.theta, before.sigma, features))
    np.testing.assert_allclose(kls, [0.08, 0.08 / 2**0.5, 0.08 / 3**0.5], rtol=1e-9)


@pytest.mark.parametrize("update", [enac.update, reinforce.update], ids=["enac", "reinforce"])
def test_mirror_keeps_the_symmetry_breaking_weights_where_they_were(update):
    """With `mirror` (the default) a step moves only v_l <- d cos ω and v_ω <- ω; the cross weights, which a
    left-right symmetric task has no use for, stay put. Without it, noise moves them."""
    rng = np.random.default_rng(4)
    policy = GaussianLinearPolicy(np.array([[0.5, 0.05], [-0.02, 2.0]]), np.array([0.3, 0.5]))
    batch = _batch(rng, policy, reward=lambda psi, _: np.full(15, psi[0, 0] + psi[0, 1] + psi[1, 0]) / 15)
    mirrored = update(policy, batch, PGConfig(initial="user"))
    np.testing.assert_array_equal(mirrored.theta[[0, 1], [1, 0]], policy.theta[[0, 1], [1, 0]])
    assert not np.allclose(mirrored.theta[0, 0], policy.theta[0, 0])
    free = update(policy, batch, PGConfig(initial="user", mirror=False))
    assert not np.allclose(free.theta[[0, 1], [1, 0]], policy.theta[[0, 1], [1, 0]])


def test_enac_with_mirror_regresses_on_the_symmetric_weights_only():
    """Returns that are ψ_iᵀ w* + J over the two symmetric weights: the mirrored regression recovers w*."""
    rng = np.random.default_rng(5)
    policy = GaussianLinearPolicy(np.array([[0.4, 0.0], [0.0, 1.5]]), np.array([0.2, 0.4]))
    w_star = np.array([[1.3, 0.0], [0.0, -0.7]])
    batch = _batch(rng, policy, reward=lambda psi, _: np.r_[float(np.sum(psi * w_star)) + 3.0, np.zeros(14)])
    w, _, J = enac.natural_gradient(policy, batch[:4], PGConfig(ridge=0.0))  # 3 unknowns: 4 episodes suffice
    np.testing.assert_allclose(w, w_star, atol=1e-8)
    assert pytest.approx(3.0, abs=1e-8) == J


def test_start_state_baseline_removes_what_the_start_explains():
    """Returns that depend only on the start (d_0, |ω_0|) leave no advantage, so no REINFORCE gradient."""
    rng = np.random.default_rng(6)
    policy = GaussianLinearPolicy(np.array([[0.5, 0.0], [0.0, 2.0]]), np.array([0.3, 0.5]))
    batch = [
        (s, a, np.r_[np.zeros(14), 50.0 - 7.0 * s[0, 0] + 3.0 * abs(np.radians(s[0, 1]))])
        for s, a, _ in _batch(rng, policy)
    ]
    returns = np.array([r.sum() for _, _, r in batch])
    np.testing.assert_allclose(reinforce.advantages(batch, returns), 0.0, atol=1e-9)
    g_start, _ = reinforce.gradient(policy, batch, 1.0, start_baseline=True)
    g_plain, _ = reinforce.gradient(policy, batch, 1.0, start_baseline=False)
    assert np.abs(g_start).max() < 1e-9 * np.abs(g_plain).max()


@pytest.mark.parametrize("update", [enac.update, reinforce.update], ids=["enac", "reinforce"])
@pytest.mark.parametrize("step_rule", ["kl", "fixed"])
def test_a_step_moves_theta_toward_the_actions_that_pay(update, step_rule):
    """Rewards that pay for acting like θ* (−‖a − θ* φ(s)‖² a step): every step, under either rule, brings θ
    closer to θ*, where the expected reward is highest (the sign of the update, which no other test here
    pins down: a step that moved away would pass the scale and shape tests above)."""
    rng = np.random.default_rng(3)
    target = np.array([[0.2, 0.0], [0.0, 3.0]])  # mirror-symmetric, as the updates keep θ by default
    policy = GaussianLinearPolicy(np.array([[0.5, 0.0], [0.0, 2.0]]), np.array([0.15, 0.3]))
    config = PGConfig(step_rule=step_rule, epsilon=0.05, alpha=(1e-3, 1e-3), learn_sigma=False)

    def pays(states: np.ndarray, actions: np.ndarray, theta: np.ndarray) -> np.ndarray:
        return -np.sum((actions - phi(states[: len(actions)]) @ theta.T) ** 2, axis=1)

    for _ in range(3):
        batch = [(s, a, pays(s, a, target)) for s, a, _ in _batch(rng, policy, n=40)]
        stepped = update(policy, batch, config)
        assert np.linalg.norm(stepped.theta - target) < np.linalg.norm(policy.theta - target), stepped.theta
        policy = stepped
