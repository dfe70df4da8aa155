"""Episodic REINFORCE (Williams 1992) with a Gaussian linear policy, as in the paper §2.2.

Policy, per action dimension j (v_l, v_ω):   a_j ~ N(θ_j · φ(s), σ_j²),  φ from `services.policies`.

| symbol | shape   | meaning                                                        |
|--------|---------|----------------------------------------------------------------|
| θ      | (2, n)  | policy weights; row 0 -> v_l (m/s), row 1 -> v_ω (rad/s)        |
| σ      | (2,)    | exploration std per action dimension, kept in [σ_min, σ_max]    |
| η      | (2, 1)  | step size per action row: the paper's fixed (α_l, α_ω), or the  |
|        |         | `kl` rule's η = sqrt(2ε / gᵀFg) (`step_size.py`, eq. S1)         |
| α_σ    | scalar  | learning rate of log σ                                          |
| γ      | scalar  | discount of the episodic return R = Σ_h γ^h r_h                |

Update from a batch of N trajectories τ_i (Peters & Schaal 2008, episodic REINFORCE):

    V̂(s_0) = vᵀ [1, d_0, |ω_0|],  v by least squares of R_i on the start states  (eq. R0)
    ψ_i   = Σ_h ∇_θ log π(a_h | s_h) = Σ_h (a_h - θ φ_h) / σ² ⊗ φ_h          (eq. R1)
    A_i   = R_i - V̂(s_0,i)               (or R_i without `start_baseline`)
    b_k   = Σ_i ψ_ik² A_i / Σ_i ψ_ik²     (optimal per-parameter baseline)     (eq. R2)
    g_k   = (1/N) Σ_i ψ_ik (A_i - b_k)                                         (eq. R3)
    θ_j  += η_j g_j   (under `fixed`, η_j = α_j and the step is capped at `max_step` per row) (eq. R4)

The start-state baseline (eq. R0) removes what the start alone explains: a far target costs more motion
and fails more often whatever θ does, and on a task every start succeeds on, that spread is most of the
returns' variance (docs/learning.md, "Baselines"). It depends on the start, not on the actions, so the
gradient stays unbiased (up to the usual bias of fitting it on the batch itself).
With `mirror`, only the mirror-symmetric weights move (`services.policies.MIRROR_MASK`).

σ is adapted through ρ = log σ, with ∇_ρ log π = (a - μ)²/σ² - 1 and the same baseline; the paper's
σ += α_σ ∇_σ can make σ negative, the log form cannot, and the clip keeps it away from 0.
The actions in a trajectory are the *sampled* ones, before the environment clips them to ±1.5.

Episodes that followed the user policy (`policy_source == "user"`, the paper's Table 2 schedule) are cloned
into θ instead (least squares on φ), so learning starts from π_u.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import ClassVar

import numpy as np

from services.learner.gaussian_pg import Batch, GaussianPGLearner, PGConfig
from services.learner.step_size import step_scale
from services.policies import GaussianLinearPolicy


def discounted_return(rewards: np.ndarray, gamma: float) -> float:
    """R = Σ_h γ^h r_h."""
    return float(np.sum(rewards * gamma ** np.arange(len(rewards))))


def start_features(batch: Batch) -> np.ndarray:
    """(N, 3): [1, d_0 (m), |ω_0| (rad)] of each trajectory's first state; the value of a start is even
    in ω_0 by mirror symmetry."""
    s0 = np.array([states[0] for states, _, _ in batch], dtype=np.float64).reshape(len(batch), -1)
    return np.column_stack([np.ones(len(batch)), s0[:, 0], np.abs(np.radians(s0[:, 1]))])


def advantages(batch: Batch, returns: np.ndarray) -> np.ndarray:
    """A_i = R_i - V̂(s_0,i), V̂ the least-squares fit of the returns on `start_features` (eq. R0)."""
    X = start_features(batch)
    v = np.linalg.lstsq(X, returns, rcond=None)[0]
    return returns - X @ v


def score(
    theta: np.ndarray, sigma: np.ndarray, features: np.ndarray, actions: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(ψ_θ (m, n), ψ_ρ (m,)): Σ_h ∇ log π over one trajectory (eq. R1), for θ and ρ = log σ.

    features: (H, n) φ of the states the actions were taken in; actions: (H, m) sampled actions.
    """
    residual = actions - features @ theta.T  # (H, m)
    psi_theta = (residual / sigma**2).T @ features  # (m, n)
    psi_rho = np.sum(residual**2 / sigma**2 - 1.0, axis=0)  # (m,)
    return psi_theta, psi_rho


def baselined_mean(psi: np.ndarray, returns: np.ndarray) -> np.ndarray:
    """g_k = (1/N) Σ_i ψ_ik (R_i - b_k) with b_k the optimal baseline (eqs. R2-R3). psi: (N, ...)."""
    r = returns.reshape((-1,) + (1,) * (psi.ndim - 1))
    sq = psi**2
    denom = sq.sum(axis=0)
    b = np.where(denom > 0, (sq * r).sum(axis=0) / np.where(denom > 0, denom, 1.0), 0.0)
    return np.mean(psi * (r - b), axis=0)


def gradient_from_features(
    theta: np.ndarray,
    sigma: np.ndarray,
    features: Sequence[np.ndarray],
    actions: Sequence[np.ndarray],
    returns: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """REINFORCE estimate of (∇_θ J, ∇_ρ J) for any linear-Gaussian policy (eqs. R1-R3)."""
    scores = [score(theta, sigma, f, a) for f, a in zip(features, actions, strict=True)]
    R = np.asarray(returns, dtype=np.float64)
    return (baselined_mean(np.array([s[0] for s in scores]), R), baselined_mean(np.array([s[1] for s in scores]), R))


def gradient(
    policy: GaussianLinearPolicy, batch: Batch, gamma: float, start_baseline: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """REINFORCE estimate from trajectories (inputs (H+1, n_inputs), actions (H, 2), rewards (H,))."""
    fmap = policy.feature_map
    features = [fmap(inputs[: len(rewards)]) for inputs, _, rewards in batch]
    returns = np.array([discounted_return(rewards, gamma) for _, _, rewards in batch])
    if start_baseline:
        returns = advantages(batch, returns)
    return gradient_from_features(policy.theta, policy.sigma, features, [a for _, a, _ in batch], returns)


def update(policy: GaussianLinearPolicy, batch: Batch, config: PGConfig) -> GaussianLinearPolicy:
    """One REINFORCE step (eq. R4) on a batch, its size from `config.step_rule`; returns the new policy."""
    g_theta, g_rho = gradient(policy, batch, config.gamma, config.start_baseline)
    if config.mirror:
        g_theta = g_theta * config.feature_map.mirror_mask
    features = [config.feature_map(inputs[: len(rewards)]) for inputs, _, rewards in batch]
    step = step_scale(config.step, g_theta, policy.sigma, features) * g_theta
    if config.step_rule == "fixed":  # the paper's α has no scale of its own: cap one step's length
        norms = np.linalg.norm(step, axis=1, keepdims=True)
        step = step * np.minimum(1.0, config.max_step / np.maximum(norms, 1e-12))
    sigma = policy.sigma
    if config.learn_sigma:
        rho = np.log(policy.sigma) + np.clip(config.alpha_sigma * g_rho, -0.2, 0.2)
        sigma = np.clip(np.exp(rho), config.sigma_min, config.sigma_max)
    return GaussianLinearPolicy(policy.theta + step, sigma, features=policy.features)


class Reinforce(GaussianPGLearner):
    """Per-task REINFORCE: buffers learned-policy episodes and steps θ every `batch_size` of them."""

    name: ClassVar[str] = "reinforce"
    update = staticmethod(update)  # eq. R4
