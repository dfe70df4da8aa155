"""Step-size rules of the policy-gradient learners (docs/learning.md, "Step sizes").

A policy-gradient update is θ ← θ + η Δ, with Δ a search direction ((m, n), the shape of θ): REINFORCE's
vanilla gradient or eNAC's natural gradient. The rules for η:

- ``fixed``: η = α per action row, the paper's rule (its Table 1 grid-searches α). Its effect depends on
  the scale of the reward and of the features, so it has to be tuned per task.
- ``kl``: η is chosen so that the step changes the policy by a fixed amount, the mean per-step KL
  divergence ε between the old and the new Gaussian over the states the batch visited:

      KL̄(η) = ½ η² Δᵀ F Δ,  F the per-step Fisher matrix,  so  η = sqrt(2 ε / Δᵀ F Δ)         (eq. S1)

  For a ~ N(θ φ, diag σ²), Δᵀ F Δ = mean_h Σ_j (Δ_j · φ_h)² / σ_j²: the squared change of the mean action,
  in units of the exploration noise. Multiplying the reward by c multiplies Δ by c (REINFORCE) or keeps
  it (eNAC), and η cancels it; rescaling a feature rescales Δ's column inversely and F's quadratic form
  with it. So one ε serves every task. A change Δρ of ρ = log σ adds Σ_j Δρ_j² · 2 to the form.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

StepRuleName = Literal["fixed", "kl"]
STEP_RULES: tuple[str, ...] = ("fixed", "kl")


@dataclass(frozen=True)
class StepRule:
    """How far one update moves: ``fixed`` (α per action row) or ``kl`` (ε, mean per-step KL in nats)."""

    rule: StepRuleName = "kl"
    alpha: tuple[float, float] = (1e-5, 1e-5)
    epsilon: float = 0.02

    def __post_init__(self) -> None:
        if self.rule not in STEP_RULES:
            raise ValueError(f"step rule must be one of {', '.join(STEP_RULES)}, got {self.rule!r}")
        if len(self.alpha) != 2 or min(self.alpha) <= 0:
            raise ValueError(f"alpha must be two positive learning rates, got {self.alpha}")
        if not self.epsilon > 0:
            raise ValueError(f"epsilon must be > 0 (a KL divergence in nats), got {self.epsilon}")


def fisher_form(
    direction: np.ndarray, sigma: np.ndarray, features: list[np.ndarray], log_sigma_step: np.ndarray | None = None
) -> float:
    """Δᵀ F Δ per step (eq. S1): direction (m, n), sigma (m,), features per trajectory (H_i, n)."""
    phi = np.concatenate(features, axis=0)  # every visited state of the batch
    if len(phi) == 0:
        return 0.0
    mean_change = phi @ direction.T / sigma  # (H, m): Δ_j · φ_h in units of σ_j
    form = float(np.mean(np.sum(mean_change**2, axis=1)))
    if log_sigma_step is not None:
        form += 2.0 * float(np.sum(np.asarray(log_sigma_step) ** 2))
    return form


def step_scale(
    rule: StepRule,
    direction: np.ndarray,
    sigma: np.ndarray,
    features: list[np.ndarray],
    log_sigma_step: np.ndarray | None = None,
) -> np.ndarray:
    """η per action row (m, 1) for θ ← θ + η Δ. A zero direction (a batch with equal returns) gives 0."""
    m = direction.shape[0]
    if rule.rule == "fixed":
        return np.asarray(rule.alpha, dtype=np.float64).reshape(m, 1)
    form = fisher_form(direction, sigma, features, log_sigma_step)
    eta = np.sqrt(2.0 * rule.epsilon / form) if form > 1e-300 else 0.0  # eq. S1
    return np.full((m, 1), eta)
