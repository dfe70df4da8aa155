"""Episodic REINFORCE (Williams 1992) with a Gaussian linear policy, as in the paper §2.2.

Policy, per action dimension j (v_l, v_ω):   a_j ~ N(θ_j · φ(s), σ_j²),  φ from `features.py`.

| symbol | shape   | meaning                                                        |
|--------|---------|----------------------------------------------------------------|
| θ      | (2, n)  | policy weights; row 0 -> v_l (m/s), row 1 -> v_ω (rad/s)        |
| σ      | (2,)    | exploration std per action dimension, kept in [σ_min, σ_max]    |
| α      | (2,)    | learning rate per action dimension (α_l, α_ω), the paper's pair |
| α_σ    | scalar  | learning rate of log σ                                          |
| γ      | scalar  | discount of the episodic return R = Σ_h γ^h r_h                |

Update from a batch of N trajectories τ_i (Peters & Schaal 2008, episodic REINFORCE):

    ψ_i   = Σ_h ∇_θ log π(a_h | s_h) = Σ_h (a_h - θ φ_h) / σ² ⊗ φ_h          (eq. R1)
    b_k   = Σ_i ψ_ik² R_i / Σ_i ψ_ik²     (optimal per-parameter baseline)     (eq. R2)
    g_k   = (1/N) Σ_i ψ_ik (R_i - b_k)                                         (eq. R3)
    θ_j  += α_j g_j   (step clipped to `max_step` in norm per row)             (eq. R4)

σ is adapted through ρ = log σ, with ∇_ρ log π = (a - μ)²/σ² - 1 and the same baseline; the paper's
σ += α_σ ∇_σ can make σ negative, the log form cannot, and the clip keeps it away from 0.
The actions in a trajectory are the *sampled* ones, before the environment clips them to ±1.5.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from services.learner.features import N_ACTIONS, N_FEATURES, phi


@dataclass(frozen=True)
class ReinforceConfig:
    alpha: tuple[float, float] = (1e-5, 1e-5)  # (α_l, α_ω); α_l = 1e-4 diverges on task 3 within 300 episodes
    alpha_sigma: float = 2e-4
    sigma_init: tuple[float, float] = (0.15, 0.3)  # (m/s, rad/s)
    sigma_min: float = 0.02
    sigma_max: float = 1.0
    # γ = 1: success comes after 25-70 steps, and γ = 0.9 would shrink its +100 to under 7 against the motion
    # cost, making "stand still" nearly optimal; the paper's tables report undiscounted returns too.
    gamma: float = 1.0
    batch_size: int = 20
    max_step: float = 0.25  # per-row norm cap of one θ step

    def __post_init__(self) -> None:
        if len(self.alpha) != 2 or min(self.alpha) <= 0:
            raise ValueError(f"alpha must be two positive learning rates, got {self.alpha}")
        if not 0.0 < self.gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1], got {self.gamma}")
        if self.batch_size < 2:
            raise ValueError(f"batch_size must be >= 2 (the baseline needs a batch), got {self.batch_size}")
        if not 0 < self.sigma_min <= min(self.sigma_init) and max(self.sigma_init) <= self.sigma_max:
            raise ValueError("need 0 < sigma_min <= sigma_init <= sigma_max")


@dataclass
class GaussianPolicy:
    """a ~ N(θ φ(s), diag σ²)."""

    theta: np.ndarray = field(default_factory=lambda: np.zeros((N_ACTIONS, N_FEATURES)))
    sigma: np.ndarray = field(default_factory=lambda: np.array([0.15, 0.3]))

    def mean(self, state: np.ndarray) -> np.ndarray:
        return self.theta @ phi(state)

    def sample(self, state: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return self.mean(state) + self.sigma * rng.standard_normal(N_ACTIONS)


def discounted_return(rewards: np.ndarray, gamma: float) -> float:
    """R = Σ_h γ^h r_h."""
    return float(np.sum(rewards * gamma ** np.arange(len(rewards))))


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


def _baselined_mean(psi: np.ndarray, returns: np.ndarray) -> np.ndarray:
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
    return (_baselined_mean(np.array([s[0] for s in scores]), R), _baselined_mean(np.array([s[1] for s in scores]), R))


def gradient(
    policy: GaussianPolicy, batch: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]], gamma: float
) -> tuple[np.ndarray, np.ndarray]:
    """REINFORCE estimate from trajectories (states (H+1, 2), actions (H, 2), rewards (H,)) of the task."""
    features = [phi(states[: len(rewards)]) for states, _, rewards in batch]
    returns = np.array([discounted_return(rewards, gamma) for _, _, rewards in batch])
    return gradient_from_features(policy.theta, policy.sigma, features, [a for _, a, _ in batch], returns)


def update(policy: GaussianPolicy, batch, config: ReinforceConfig) -> GaussianPolicy:
    """One REINFORCE step (eq. R4) on a batch; returns the new policy."""
    g_theta, g_rho = gradient(policy, batch, config.gamma)
    step = np.asarray(config.alpha)[:, None] * g_theta
    norms = np.linalg.norm(step, axis=1, keepdims=True)
    step = step * np.minimum(1.0, config.max_step / np.maximum(norms, 1e-12))
    rho = np.log(policy.sigma) + np.clip(config.alpha_sigma * g_rho, -0.2, 0.2)
    sigma = np.clip(np.exp(rho), config.sigma_min, config.sigma_max)
    return GaussianPolicy(policy.theta + step, sigma)


@dataclass
class CloningStats:
    """Running least-squares statistics ΦᵀΦ (n, n) and ΦᵀA (n, 2) of a user's (state, action) pairs, so
    cloning costs the same however many user episodes came before."""

    gram: np.ndarray = field(default_factory=lambda: np.zeros((N_FEATURES, N_FEATURES)))
    cross: np.ndarray = field(default_factory=lambda: np.zeros((N_FEATURES, N_ACTIONS)))

    def add(self, states: np.ndarray, actions: np.ndarray) -> None:
        features = phi(states)
        self.gram = self.gram + features.T @ features
        self.cross = self.cross + features.T @ actions

    def theta(self, ridge: float = 1e-6) -> np.ndarray:
        """θ (2, n) = argmin Σ ||a - θ φ(s)||² + ridge ||θ||²."""
        return np.linalg.solve(self.gram + ridge * np.eye(N_FEATURES), self.cross).T


def fit_to_demonstrations(states: np.ndarray, actions: np.ndarray, ridge: float = 1e-6) -> np.ndarray:
    """θ by least squares of actions (N, 2) on φ(states) (N, 2): behaviour cloning of the user policy."""
    features = phi(states)
    gram = features.T @ features + ridge * np.eye(N_FEATURES)
    return np.linalg.solve(gram, features.T @ actions).T


class Reinforce:
    """Per-task REINFORCE: buffers learned-policy episodes and steps θ every `batch_size` of them.

    Episodes that followed the user policy (the paper's Table 2 schedule) are cloned into θ instead:
    θ ← least squares of the user's actions on φ, so learning starts from π_u.
    """

    name = "reinforce"

    def __init__(self, config: ReinforceConfig | None = None):
        self.config = config or ReinforceConfig()
        self.policies: dict[int, GaussianPolicy] = {}
        self.batches: dict[int, list] = {}
        self.user_data: dict[int, CloningStats] = {}
        self.updates: dict[int, int] = {}

    def policy(self, task: int) -> GaussianPolicy:
        if task not in self.policies:
            self.policies[task] = GaussianPolicy(np.zeros((N_ACTIONS, N_FEATURES)), np.array(self.config.sigma_init))
        return self.policies[task]

    acting_policy = policy  # the policy the agent runs on `task` (same interface as PGELLALearner)

    def observe(
        self, task: int, states: np.ndarray, actions: np.ndarray, rewards: np.ndarray, from_user: bool = False
    ) -> bool:
        """Take one episode; returns True when the task's policy changed."""
        if from_user:
            stats = self.user_data.setdefault(task, CloningStats())
            stats.add(states[: len(rewards)], actions)
            self.policies[task] = GaussianPolicy(stats.theta(), self.policy(task).sigma.copy())
            return True
        batch = self.batches.setdefault(task, [])
        batch.append((states, actions, rewards))
        if len(batch) < self.config.batch_size:
            return False
        self.policies[task] = update(self.policy(task), batch, self.config)
        self.batches[task] = []
        self.updates[task] = self.updates.get(task, 0) + 1
        return True
