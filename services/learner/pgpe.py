"""PGPE: policy gradients with parameter-based exploration (Sehnke et al., Neural Networks 2010), sarl's
third base learner (docs/lifelong.md, "PGPE").

Exploration moves from the actions to the weights. Each episode runs the deterministic policy at one
perturbed θ for its whole length, so a bias such as a bearing correction is tried for 150 steps at once,
where per-step action noise averages out (the probes of docs/lifelong.md).

| symbol | shape  | meaning                                                                       |
|--------|--------|-------------------------------------------------------------------------------|
| μ      | (m,)   | the mean searched: vec θ (m = d), or a code s in a basis (LPG-FTW, m = k)     |
| B      | (d, m) | the directions z moves vec θ in: the identity, or an orthonormal basis of L   |
| z_i    | (m,)   | episode i's perturbation: it ran θ = θ(μ) + B z_i, z ~ N(0, σ_p² I_m)        |
| R_i    | scalar | its return Σ_h γ^h r_h                                                        |
| σ_p    | scalar | the perturbation's std (`PGConfig.parameter_sigma`)                            |
| α      | scalar | the step (`PGConfig.pgpe_alpha`)                                               |

Episodes come in antithetic twins: after an episode at z the learner asks for −z (`noise_mirror`), so a
session of N episodes (N = `batch_size`, 2 by default) holds N/2 pairs. The update of a session is

    Δμ = α / (N s_R) Σ_i (R_i − R̄) z_i                                            (eq. P1)

with R̄ the session's mean return, so for one pair Δμ = α (R₊ − R₋) z / (2 s_R): the symmetric-sampling
estimate. s_R is the standard deviation of the task's last `return_window` returns, and at least
`return_floor`                                                                              (eq. P2)
(PGPE's return normalization), which keeps the step's length in units of z whatever the reward's scale.
The floor is what lets a solved task settle: once every recent episode succeeds the returns' spread
collapses, and without it a difference of a few steps' cost would still make a step as long as the first
(measured: tasks solved at 20 trajectories lost at 40, docs/lifelong.md).
σ_p adapts as in Sehnke et al.'s symmetric sampling, from how a pair's mean return compares with the
recent mean b:

    σ_p += α_σ ((R₊ + R₋)/2 − b) / s_R · (‖z‖²/m − σ_p²) / σ_p                     (eq. P3)

so draws longer than σ_p that paid widen it and draws that cost narrow it: near a task's optimum every
perturbation costs, σ_p shrinks, and a solved task stops being pushed off its optimum. An episode
without z (an agent from before PGPE, or one that ran action noise) counts as z = 0: its return enters R̄
and s_R, its direction nothing.
"""

from __future__ import annotations

from dataclasses import replace
from typing import ClassVar

import numpy as np

from schemas.messages import PolicyParams, Trajectory
from services.features import N_ACTIONS, FeatureMap
from services.learner import persistence as ps
from services.learner.gaussian_pg import GaussianTasks, PGConfig, consume_continuous
from services.learner.reinforce import discounted_return
from services.policies import GaussianLinearPolicy, ParameterExploringPolicy, gaussian_params

#: The least s_R divided by: two equal returns give s_R = 0, and then the step is 0 whatever z was.
MIN_SCALE = 1e-9


def direction(noises: np.ndarray, returns: np.ndarray, scale: float) -> np.ndarray:
    """Σ_i (R_i − R̄) z_i / (N s_R) (eq. P1 without α): noises (N, m), returns (N,) -> (m,)."""
    noises, returns = np.asarray(noises, np.float64), np.asarray(returns, np.float64)
    advantage = returns - returns.mean()
    return advantage @ noises / (len(returns) * max(scale, MIN_SCALE))


def return_scale(recent: list[float], session: np.ndarray) -> float:
    """s_R (eq. P2): the std of the last returns (`recent`, which include the session's), or the session's
    spread while fewer than two are known."""
    values = np.asarray(recent if len(recent) >= 2 else session, np.float64)
    return float(values.std()) if len(values) >= 2 else 0.0


class Perturbations:
    """Per task: the z of each learned episode of the session in progress (in the order of the learner's
    session) and the last `window` returns (s_R). The learners that run PGPE keep one of these beside
    their sessions of (inputs, actions, rewards)."""

    def __init__(self, window: int, sigma0: float = 0.3):
        self.window, self.sigma0 = window, sigma0
        self.noises: dict[int, list[np.ndarray]] = {}
        self.recent: dict[int, list[float]] = {}
        self.sigma: dict[int, float] = {}  # σ_p of the tasks whose σ_p has moved (eq. P3)

    @classmethod
    def of(cls, config: PGConfig, arrays: dict[str, np.ndarray] | None = None) -> Perturbations:
        """Empty for `config`'s settings, or the state a checkpoint's `arrays` hold ("pgpe_*")."""
        return cls.from_state(config.return_window, config.parameter_sigma, "pgpe", arrays or {})

    def sigma_of(self, task: int) -> float:
        return self.sigma.get(task, self.sigma0)

    def add(self, task: int, z: np.ndarray | None, ret: float, m: int) -> None:
        """Record an episode's z (None: z = 0) and return. ValueError when z is not (m,)."""
        z = np.zeros(m) if z is None else np.asarray(z, np.float64)
        if z.shape != (m,):
            raise ValueError(f"parameter_noise of task {task} has {z.size} entries, the policy searches {m}")
        self.noises.setdefault(task, []).append(z)
        recent = self.recent.setdefault(task, [])
        recent.append(float(ret))
        del recent[: -self.window]

    def mirror(self, task: int) -> np.ndarray | None:
        """The z whose twin −z the next episode should run: the session's last, while it is unpaired."""
        noises = self.noises.get(task, [])
        return noises[-1].copy() if len(noises) % 2 == 1 and np.any(noises[-1]) else None

    def step(self, task: int, returns: np.ndarray, alpha: float, floor: float = 0.0, alpha_sigma: float = 0.0):
        """Δμ (m,) of the session just completed (eq. P1, s_R at least `floor`), which is then cleared;
        with `alpha_sigma`, σ_p moves too (eq. P3)."""
        noises = np.array(self.noises.pop(task))
        scale = max(return_scale(self.recent[task], returns), floor)
        if alpha_sigma:
            self._adapt_sigma(task, noises, returns, scale, alpha_sigma)
        return alpha * direction(noises, returns, scale)

    def _adapt_sigma(self, task: int, noises: np.ndarray, returns: np.ndarray, scale: float, rate: float) -> None:
        """σ_p += α_σ mean over the session's twins of ((R₊ + R₋)/2 − b)/s_R (‖z‖²/m − σ_p²)/σ_p (eq. P3),
        b the mean of the recent returns; at most ×1.5 or ×0.5 a session."""
        sigma, baseline, m = self.sigma_of(task), float(np.mean(self.recent[task])), noises.shape[1]
        twins = [i for i in range(len(noises) - 1) if np.any(noises[i]) and np.array_equal(noises[i + 1], -noises[i])]
        terms = [((returns[i] + returns[i + 1]) / 2 - baseline) / max(scale, MIN_SCALE)
                 * (noises[i] @ noises[i] / m - sigma**2) / sigma for i in twins]  # fmt: skip
        if terms:
            self.sigma[task] = float(np.clip(sigma + rate * np.mean(terms), 0.5 * sigma, 1.5 * sigma))

    def reset(self, task: int) -> None:
        """Forget a session in progress (its mean moved for another reason: a user episode, an adoption)."""
        self.noises.pop(task, None)

    def state(self, prefix: str) -> dict[str, np.ndarray]:
        noises = {t: np.array(v).reshape(len(v), -1) for t, v in self.noises.items() if v}
        recent = {t: np.array(v) for t, v in self.recent.items()}
        sigma = {t: np.array(v) for t, v in self.sigma.items()}
        return {**ps.pack_task_arrays(f"{prefix}_noise", noises), **ps.pack_task_arrays(f"{prefix}_recent", recent),
                **ps.pack_task_arrays(f"{prefix}_sigma", sigma)}  # fmt: skip

    @classmethod
    def from_state(cls, window: int, sigma0: float, prefix: str, arrays: dict[str, np.ndarray]) -> Perturbations:
        """The state `state` saved; a checkpoint from before PGPE has none, and loads empty."""
        out = cls(window, sigma0)
        out.sigma = {t: float(a) for t, a in ps.unpack_task_arrays(f"{prefix}_sigma", arrays).items()}
        out.noises = {t: list(a) for t, a in ps.unpack_task_arrays(f"{prefix}_noise", arrays).items()}
        out.recent = {t: a.tolist() for t, a in ps.unpack_task_arrays(f"{prefix}_recent", arrays).items()}
        return out


def search_size(config: PGConfig) -> int:
    """m of a search in θ: every weight, or the mirror-symmetric ones (`theta_basis`)."""
    basis = theta_basis(config)
    return N_ACTIONS * config.feature_map.n if basis is None else basis.shape[1]


def theta_basis(config: PGConfig) -> np.ndarray | None:
    """B of a search in θ: None (the identity), or with `mirror` the columns of the mirror-symmetric
    weights, the only ones the action-noise learners move too."""
    if not config.mirror:
        return None
    mask = config.feature_map.mirror_mask.reshape(-1)  # (PGConfig refuses a mirror without one)
    return np.eye(mask.size)[:, mask.astype(bool)]


def theta_step(policy: GaussianLinearPolicy, config: PGConfig, perturbations: Perturbations, task: int,
               returns: np.ndarray) -> np.ndarray:  # fmt: skip
    """θ (2, n) after the session just completed (eq. P1 mapped through B)."""
    step = perturbations.step(task, returns, config.pgpe_alpha, config.return_floor, config.pgpe_alpha_sigma)
    basis = theta_basis(config)
    return policy.theta + (step if basis is None else basis @ step).reshape(policy.theta.shape)


def exploring(policy: GaussianLinearPolicy, sigma_p: float, mirror: np.ndarray | None,
              basis: np.ndarray | None = None) -> ParameterExploringPolicy:  # fmt: skip
    """The policy an agent runs to explore around `policy`'s θ (its σ is sent, and unused)."""
    return ParameterExploringPolicy(policy, sigma_p, basis, mirror)


class PGPE:
    """Single-task PGPE: per task a mean θ (vec θ searched directly, B = I), stepped every `batch_size`
    learned episodes (eq. P1). Starts, transfer, cloning of user episodes and adoption are REINFORCE's
    (`GaussianTasks`)."""

    name: ClassVar[str] = "pgpe"
    on_policy: ClassVar[bool] = True
    #: One antithetic pair a session: 20 steps in 40 episodes (the probes of docs/lifelong.md).
    default_config: ClassVar[PGConfig] = PGConfig(batch_size=2)

    def __init__(self, config: PGConfig | None = None):
        self.config = config or self.default_config
        self.tasks = GaussianTasks(self.config)
        self.perturbations = Perturbations.of(self.config)

    @property
    def feature_map(self) -> FeatureMap:
        return self.config.feature_map

    def observe(self, task: int, inputs: np.ndarray, actions: np.ndarray, rewards: np.ndarray,
                from_user: bool = False, noise: np.ndarray | None = None) -> bool:  # fmt: skip
        """Take one episode (with its z); True when the published policy changed (a step, or a mirror asked)."""
        if from_user:
            self.perturbations.reset(task)
            return self.tasks.observe(task, (inputs, actions, rewards), True, lambda p, b: p)
        policy, c = self.tasks.policy(task), self.config
        self.perturbations.add(task, noise, discounted_return(rewards, c.gamma), search_size(c))
        batch = self.tasks.batches.setdefault(task, [])
        batch.append((inputs, actions, rewards))
        if len(batch) < c.batch_size:
            return True  # the next episode runs the twin
        returns = np.array([discounted_return(r, c.gamma) for _, _, r in batch])
        theta = theta_step(policy, c, self.perturbations, task, returns)  # eq. P1
        self.tasks.policies[task] = replace(policy, theta=theta)
        self.tasks.batches[task] = []
        self.tasks.updates[task] = self.tasks.updates.get(task, 0) + 1
        return True

    def consume(self, trajectory: Trajectory) -> list[int]:
        return consume_continuous(self.observe, trajectory, self.feature_map, pgpe=True)

    def acting_policy(self, task: int) -> ParameterExploringPolicy:
        c = self.config
        p = self.perturbations
        return exploring(self.tasks.policy(task), p.sigma_of(task), p.mirror(task), theta_basis(c))

    def policy_params(self, task: int, version: int) -> PolicyParams:
        return gaussian_params(self.name, task, version, self.acting_policy(task))

    def known_tasks(self) -> list[int]:
        return sorted(self.tasks.policies)

    def buffered_steps(self) -> int:
        return sum(len(rewards) for batch in self.tasks.batches.values() for _, _, rewards in batch)

    def adopt(self, params: PolicyParams) -> bool:
        """Start a task from another PG learner's policy (its θ; σ is kept for the wire only)."""
        self.perturbations.reset(params.task_index)
        self.tasks.batches.pop(params.task_index, None)
        return self.tasks.adopt(params)

    def state_dict(self) -> tuple[dict, dict[str, np.ndarray]]:
        meta, arrays = self.tasks.state_dict()
        return meta, {**arrays, **self.perturbations.state("pgpe")}

    @classmethod
    def from_state(cls, meta: dict, arrays: dict[str, np.ndarray]) -> PGPE:
        learner = cls()
        learner.tasks = GaussianTasks.from_state(meta, arrays)
        learner.config = learner.tasks.config
        learner.perturbations = Perturbations.of(learner.config, arrays)
        return learner
