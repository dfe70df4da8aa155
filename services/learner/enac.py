"""Episodic Natural Actor-Critic (eNAC; Peters & Schaal 2008, "Natural Actor-Critic", Table 1) with the
Gaussian linear policy of `services.policies`: the natural-gradient base learner of the PG-ELLA paper's
experiments.

| symbol | shape      | meaning                                                             |
|--------|------------|---------------------------------------------------------------------|
| θ      | (2, n)     | policy weights; row 0 -> v_l (m/s), row 1 -> v_ω (rad/s)             |
| ρ      | (2,)       | log σ, moved with θ when `learn_sigma`                               |
| ψ_i    | (p,)       | Σ_h ∇ log π(a_h | s_h) of trajectory i over (θ, ρ), p = 2n (+ 2)      |
| w      | (p,)       | the natural gradient, F⁻¹ ∇J                                         |
| J      | scalar     | the regression's offset: the batch's value estimate (a baseline)     |
| v      | (3,)       | with `start_baseline`: J(s_0) = vᵀ [1, d_0, |ω_0|] in place of J     |

Update from a batch of N trajectories τ_i with returns R_i = Σ_h γ^h r_h:

    ψ_i = Σ_h ∇_(θ,ρ) log π(a_h | s_h)                                               (eq. N1)
    [w; J] = argmin Σ_i (R_i - ψ_iᵀ w - J)²  (+ ridge ||w||²), by least squares       (eq. N2)
    (with `start_baseline`, J is J(s_0) = vᵀ [1, d_0, |ω_0|], the episodic NAC's value of the start state)
    θ ← θ + η w_θ,  ρ ← ρ + η w_ρ,  η from the step rule (`step_size.py`)             (eq. N3)

The compatible-function regression (eq. N2) makes w the natural gradient: invariant to how θ is
parameterized, so a rescaled feature changes nothing. Under the default `kl` rule η also cancels the
reward's scale, so one ε serves every task; under `fixed`, η = α.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from services.features import N_ACTIONS
from services.learner.gaussian_pg import Batch, GaussianPGLearner, PGConfig
from services.learner.reinforce import discounted_return, score, start_features
from services.learner.step_size import step_scale
from services.policies import GaussianLinearPolicy


def compatible_regression(psi: np.ndarray, returns: np.ndarray, offset: np.ndarray, ridge: float) -> np.ndarray:
    """[w; J]: least squares of the returns (N,) on [ψ_i, offset_i] (eq. N2), ψ (N, p), offset (N, q), the
    ridge on w relative to the Gram matrix's mean diagonal. w is the natural gradient in ψ's coordinates."""
    design = np.hstack([psi, offset])  # eq. N2: [ψ_i, 1] or [ψ_i, 1, d_0, |ω_0|]
    gram = design.T @ design
    p = psi.shape[1]
    gram[:p, :p] += ridge * np.eye(p) * max(np.trace(gram) / len(gram), 1e-12)
    return np.linalg.lstsq(gram, design.T @ returns, rcond=None)[0]


def natural_gradient(
    policy: GaussianLinearPolicy, batch: Batch, config: PGConfig
) -> tuple[np.ndarray, np.ndarray, float]:
    """(w_θ (2, n), w_ρ (2,), J): the eNAC regression (eqs. N1-N2) on a batch of the task's trajectories;
    J is the batch's mean value estimate."""
    fmap = policy.feature_map
    features = [fmap(inputs[: len(rewards)]) for inputs, _, rewards in batch]
    scores = [score(policy.theta, policy.sigma, f, a) for f, (_, a, _) in zip(features, batch, strict=True)]
    free = (fmap.mirror_mask if config.mirror else np.ones_like(policy.theta)).ravel() > 0  # the θ entries we move
    rho_part = (lambda s_rho: s_rho) if config.learn_sigma else (lambda s_rho: s_rho[:0])
    psi = np.array([np.concatenate([s_theta.ravel()[free], rho_part(s_rho)]) for s_theta, s_rho in scores])
    returns = np.array([discounted_return(r, config.gamma) for _, _, r in batch])
    offset = start_features(batch) if config.start_baseline else np.ones((len(batch), 1))
    solution = compatible_regression(psi, returns, offset, config.ridge)
    p = psi.shape[1]
    n_theta = int(free.sum())
    w_theta = np.zeros(policy.theta.size)
    w_theta[free] = solution[:n_theta]
    w_theta = w_theta.reshape(policy.theta.shape)
    w_rho = solution[n_theta:p] if config.learn_sigma else np.zeros(N_ACTIONS)
    return w_theta, w_rho, float(np.mean(offset @ solution[p:]))


def update(policy: GaussianLinearPolicy, batch: Batch, config: PGConfig) -> GaussianLinearPolicy:
    """One eNAC step (eq. N3); returns the new policy."""
    w_theta, w_rho, _ = natural_gradient(policy, batch, config)
    features = [policy.feature_map(inputs[: len(rewards)]) for inputs, _, rewards in batch]
    eta = step_scale(config.step, w_theta, policy.sigma, features, w_rho if config.learn_sigma else None)
    theta = policy.theta + eta * w_theta
    sigma = policy.sigma
    if config.learn_sigma:
        rho = np.log(policy.sigma) + np.clip(eta[:, 0] * w_rho, -0.5, 0.5)
        sigma = np.clip(np.exp(rho), config.sigma_min, config.sigma_max)
    return GaussianLinearPolicy(theta, sigma, features=policy.features)


class ENAC(GaussianPGLearner):
    """Per-task eNAC: buffers learned-policy episodes and takes a natural step every `batch_size`."""

    name: ClassVar[str] = "enac"
    #: Batches of 5: the mirrored regression has 3 unknowns, and twice the updates of REINFORCE's batches
    #: of 10 carried eNAC off the plateau around θ_u more often (docs/learning.md, "The base learners").
    default_config: ClassVar[PGConfig] = PGConfig(batch_size=5)
    update = staticmethod(update)  # eq. N3
