"""Episodic REINFORCE (Williams 1992) with a Gaussian linear policy, as in the paper §2.2.

Policy, per action dimension j (v_l, v_ω):   a_j ~ N(θ_j · φ(s), σ_j²),  φ from `services.policies`.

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

Episodes that followed the user policy (`policy_source == "user"`, the paper's Table 2 schedule) are cloned
into θ instead (least squares on φ), so learning starts from π_u.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import ClassVar

import numpy as np

from schemas.messages import PolicyParams, Trajectory
from services.learner import persistence as ps
from services.policies import (
    FEATURES_NAME,
    N_ACTIONS,
    N_FEATURES,
    SIGMA_DEFAULT,
    CloningStats,
    GaussianLinearPolicy,
    gaussian_params,
    phi,
)


@dataclass(frozen=True)
class ReinforceConfig:
    alpha: tuple[float, float] = (1e-5, 1e-5)  # (α_l, α_ω); α_l = 1e-4 diverges on task 3 within 300 episodes
    alpha_sigma: float = 2e-4
    sigma_init: tuple[float, float] = SIGMA_DEFAULT  # (m/s, rad/s)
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
    policy: GaussianLinearPolicy, batch: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]], gamma: float
) -> tuple[np.ndarray, np.ndarray]:
    """REINFORCE estimate from trajectories (states (H+1, 2), actions (H, 2), rewards (H,)) of the task."""
    features = [phi(states[: len(rewards)]) for states, _, rewards in batch]
    returns = np.array([discounted_return(rewards, gamma) for _, _, rewards in batch])
    return gradient_from_features(policy.theta, policy.sigma, features, [a for _, a, _ in batch], returns)


def update(policy: GaussianLinearPolicy, batch, config: ReinforceConfig) -> GaussianLinearPolicy:
    """One REINFORCE step (eq. R4) on a batch; returns the new policy."""
    g_theta, g_rho = gradient(policy, batch, config.gamma)
    step = np.asarray(config.alpha)[:, None] * g_theta
    norms = np.linalg.norm(step, axis=1, keepdims=True)
    step = step * np.minimum(1.0, config.max_step / np.maximum(norms, 1e-12))
    rho = np.log(policy.sigma) + np.clip(config.alpha_sigma * g_rho, -0.2, 0.2)
    sigma = np.clip(np.exp(rho), config.sigma_min, config.sigma_max)
    return GaussianLinearPolicy(policy.theta + step, sigma)


Batch = list[tuple[np.ndarray, np.ndarray, np.ndarray]]  # (states (H+1, 2), actions (H, 2), rewards (H,))


def reinforce_config(meta: dict) -> ReinforceConfig:
    """A ReinforceConfig back from its JSON form (lists become tuples)."""
    return ReinforceConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in meta.items()})


def consume_continuous(observe, trajectory: Trajectory) -> list[int]:
    """The PG learners' `consume`: a continuous episode goes to `observe` (user episodes to cloning);
    F/L/R episodes carry no Gaussian-policy actions. Returns the task if its policy changed."""
    t = trajectory
    if t.mode != "continuous":
        return []
    changed = observe(t.task_index, t.states, t.actions, t.rewards, from_user=t.policy_source == "user")
    return [t.task_index] if changed else []


def adoptable_theta(params: PolicyParams) -> tuple[np.ndarray, np.ndarray] | None:
    """(θ, σ) of another PG learner's policy in our feature space, or None if it does not fit."""
    if params.theta is None or params.features != FEATURES_NAME or params.theta.shape != (N_ACTIONS, N_FEATURES):
        return None
    sigma = np.array(SIGMA_DEFAULT) if params.sigma is None else np.asarray(params.sigma)
    if sigma.shape != (N_ACTIONS,) or np.any(sigma <= 0):
        return None
    return np.array(params.theta), sigma.copy()


class Reinforce:
    """Per-task REINFORCE: buffers learned-policy episodes and steps θ every `batch_size` of them."""

    name: ClassVar[str] = "reinforce"

    def __init__(self, config: ReinforceConfig | None = None):
        self.config = config or ReinforceConfig()
        self.policies: dict[int, GaussianLinearPolicy] = {}
        self.batches: dict[int, Batch] = {}
        self.user_data: dict[int, CloningStats] = {}
        self.updates: dict[int, int] = {}

    def policy(self, task: int) -> GaussianLinearPolicy:
        """The policy the agent runs on `task` (θ = 0 until it has one)."""
        if task not in self.policies:
            self.policies[task] = GaussianLinearPolicy(
                np.zeros((N_ACTIONS, N_FEATURES)), np.array(self.config.sigma_init)
            )
        return self.policies[task]

    def observe(
        self, task: int, states: np.ndarray, actions: np.ndarray, rewards: np.ndarray, from_user: bool = False
    ) -> bool:
        """Take one episode; returns True when the task's policy changed."""
        if from_user:
            stats = self.user_data.setdefault(task, CloningStats())
            stats.add(states[: len(rewards)], actions)
            self.policies[task] = GaussianLinearPolicy(stats.theta(), self.policy(task).sigma.copy())
            return True
        batch = self.batches.setdefault(task, [])
        batch.append((states, actions, rewards))
        if len(batch) < self.config.batch_size:
            return False
        self.policies[task] = update(self.policy(task), batch, self.config)  # eq. R4
        self.batches[task] = []
        self.updates[task] = self.updates.get(task, 0) + 1
        return True

    # ------------------------------------------------------------------ the learner interface

    def consume(self, trajectory: Trajectory) -> list[int]:
        return consume_continuous(self.observe, trajectory)

    def policy_params(self, task: int, version: int) -> PolicyParams:
        return gaussian_params(self.name, task, version, self.policy(task))

    def known_tasks(self) -> list[int]:
        return sorted(self.policies)

    def adopt(self, params: PolicyParams) -> bool:
        """Start a task from another PG learner's policy (θ, σ)."""
        found = adoptable_theta(params)
        if found is None:
            return False
        self.policies[params.task_index] = GaussianLinearPolicy(*found)
        return True

    def state_dict(self) -> tuple[dict, dict[str, np.ndarray]]:
        arrays = {
            **ps.pack_task_arrays("theta", {t: p.theta for t, p in self.policies.items()}),
            **ps.pack_task_arrays("sigma", {t: p.sigma for t, p in self.policies.items()}),
            **ps.pack_episode_lists("batch", self.batches),
            **ps.pack_cloning(self.user_data),
        }
        return {"config": asdict(self.config), "updates": {str(t): n for t, n in self.updates.items()}}, arrays

    @classmethod
    def from_state(cls, meta: dict, arrays: dict[str, np.ndarray]) -> Reinforce:
        learner = cls(reinforce_config(meta["config"]))
        thetas, sigmas = ps.unpack_task_arrays("theta", arrays), ps.unpack_task_arrays("sigma", arrays)
        learner.policies = {t: GaussianLinearPolicy(thetas[t], sigmas[t]) for t in thetas}
        learner.batches = ps.unpack_episode_lists("batch", arrays, 3)
        learner.user_data = ps.unpack_cloning(arrays)
        learner.updates = {int(t): n for t, n in meta["updates"].items()}
        return learner
