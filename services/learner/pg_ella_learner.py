"""PG-ELLA's Algorithm 1 as a session loop over incoming trajectories (notes/pgella.md §2.4-2.5, §5.2-5.3).

Per task t, trajectories arrive in sessions of `session_size`:

- user episodes (the paper's π_u schedule) are cloned into α⁽ᵗ⁾ (least squares on φ), as for REINFORCE;
- a new task's first session with a learned policy is its *exploratory batch*: it ran the basis's mean
  policy L s̄ (s̄ the mean code of the observed tasks); its REINFORCE step gives α and Γ, and
  s = encode(α, Γ), without updating L. The task is warm started at θ₀ = L s and α⁽ᵗ⁾ = θ₀;
- every later session: α⁽ᵗ⁾ ← α⁽ᵗ⁾ + one REINFORCE step on the session ("one run over the
  trajectories"), Γ⁽ᵗ⁾ at the session's states, then observe(t, α, Γ), which re-fits s⁽ᵗ⁾ and L.

Acting: the agent explores with α⁽ᵗ⁾ (the paper's choice); `theta(t)` = L s⁽ᵗ⁾ is the model's policy.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from services.learner.features import N_ACTIONS, N_FEATURES, phi
from services.learner.pg_ella import PGELLA, gaussian_hessian
from services.learner.reinforce import CloningStats, GaussianPolicy, ReinforceConfig, discounted_return
from services.learner.reinforce import update as reinforce_step

D = N_ACTIONS * N_FEATURES


def to_vec(theta: np.ndarray) -> np.ndarray:
    """θ (2, n) -> α (d,), action-major (all of v_l's weights first)."""
    return np.asarray(theta, dtype=np.float64).reshape(-1)


def to_theta(alpha: np.ndarray) -> np.ndarray:
    return np.asarray(alpha, dtype=np.float64).reshape(N_ACTIONS, N_FEATURES)


@dataclass(frozen=True)
class PGELLAConfig:
    k: int = 3
    mu: float = 1e-3
    lam: float = 1e-5
    session_size: int = 20
    reinforce: ReinforceConfig = field(default_factory=ReinforceConfig)


class PGELLALearner:
    name = "pg-ella"

    def __init__(self, config: PGELLAConfig | None = None):
        self.config = config or PGELLAConfig()
        c = self.config
        self.model = PGELLA(D, c.k, c.mu, c.lam)
        self.alpha: dict[int, np.ndarray] = {}  # exploration policy α⁽ᵗ⁾ (d,)
        self.sigma: dict[int, np.ndarray] = {}
        self.sessions: dict[int, list] = {}
        self.user_data: dict[int, CloningStats] = {}
        self.warm_started: set[int] = set()

    # --------------------------------------------------------------------------------- policies

    def mean_policy(self) -> np.ndarray:
        """L s̄: the basis's average policy, the exploratory policy of a new task (zeros if T = 0)."""
        if self.model.T == 0:
            return np.zeros(D)
        s_bar = np.mean([m.s for m in self.model.tasks.values()], axis=0)
        return self.model.L @ s_bar

    def acting_policy(self, task: int) -> GaussianPolicy:
        """The policy the agent should run on `task` now."""
        alpha = self.alpha.get(task)
        if alpha is None:
            alpha = self.mean_policy()
        sigma = self.sigma.get(task, np.array(self.config.reinforce.sigma_init))
        return GaussianPolicy(to_theta(alpha), sigma.copy())

    def theta(self, task: int) -> np.ndarray:
        """θ⁽ᵗ⁾ = L s⁽ᵗ⁾ as (2, n)."""
        return to_theta(self.model.theta(task))

    # -------------------------------------------------------------------------------- sessions

    def observe(
        self, task: int, states: np.ndarray, actions: np.ndarray, rewards: np.ndarray, from_user: bool = False
    ) -> bool:
        """Take one episode; returns True when the acting policy of `task` changed."""
        if from_user:
            stats = self.user_data.setdefault(task, CloningStats())
            stats.add(states[: len(rewards)], actions)
            self.alpha[task] = to_vec(stats.theta())
            self.warm_started.add(task)  # the user policy is its start
            return True
        session = self.sessions.setdefault(task, [])
        session.append((states, actions, rewards))
        if len(session) < self.config.session_size:
            return False
        self.sessions[task] = []
        self._session(task, session)
        return True

    def _step(self, policy: GaussianPolicy, batch: list) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One REINFORCE step from `policy` on `batch`: (α (d,), Γ (d, d), σ (2,))."""
        stepped = reinforce_step(policy, batch, self.config.reinforce)
        features = [phi(s[: len(r)]) for s, _, r in batch]
        mean_rewards = np.array([discounted_return(r, 1.0) / max(len(r), 1) for _, _, r in batch])
        return to_vec(stepped.theta), gaussian_hessian(features, mean_rewards, stepped.sigma), stepped.sigma

    def _session(self, task: int, batch: list) -> None:
        alpha, hessian, self.sigma[task] = self._step(self.acting_policy(task), batch)
        if task not in self.warm_started and task not in self.model.tasks and self.model.T > 0:
            s = self.model.encode(alpha, hessian)  # exploratory batch: encode only, L untouched
            self.alpha[task] = self.model.L @ s
            self.warm_started.add(task)
            return
        self.model.observe(task, alpha, hessian)
        self.alpha[task] = alpha
        self.warm_started.add(task)

    def warm_start(self, batch: list) -> np.ndarray:
        """θ₀ = L s (2, n) from one exploratory batch run with `mean_policy()`; L is not touched."""
        policy = GaussianPolicy(to_theta(self.mean_policy()), np.array(self.config.reinforce.sigma_init))
        alpha, hessian, _ = self._step(policy, batch)
        return to_theta(self.model.L @ self.model.encode(alpha, hessian))
