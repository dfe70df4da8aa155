"""What REINFORCE and eNAC share: their configuration and the per-task store of Gaussian policies.

Both learners keep, per task, a Gaussian linear policy (θ (2, n), σ (2,)), the learned-policy episodes of
the batch in progress and the user's cloning statistics; they differ only in the update a full batch
triggers (`reinforce.update`, `enac.update`). User episodes (the paper's π_u schedule) are cloned into θ
(least squares on φ), so learning starts from π_u; a task without any starts from `initial`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields, replace
from typing import ClassVar, Literal

import numpy as np

from schemas.messages import PolicyParams, Trajectory
from services.features import DEFAULT_FEATURES, N_ACTIONS, FeatureMap, feature_map
from services.learner import persistence as ps
from services.learner.step_size import StepRule
from services.policies import SIGMA_DEFAULT, THETA_USER, CloningStats, GaussianLinearPolicy, gaussian_params

Batch = list[tuple[np.ndarray, np.ndarray, np.ndarray]]  # (inputs (H+1, n_inputs), actions (H, 2), rewards (H,))
#: The learners' exploration std (m/s, rad/s), twice π_u's: per-step noise at 10 Hz is smoothed by the
#: robot's inertia, so a small σ leaves the likelihood-ratio gradient weak (docs/learning.md, "Exploration").
PG_SIGMA = (0.3, 0.5)
INITIAL_POLICIES = ("zero", "user")
#: The single-task learners a lifelong learner (PG-ELLA, LPG-FTW) takes its steps with.
LIFELONG_BASES = ("reinforce", "enac", "pgpe", "cma-es")
TRANSFERS = ("none", "previous", "mean")


@dataclass(frozen=True)
class PGConfig:
    """Hyper-parameters of a Gaussian policy-gradient base learner (REINFORCE or eNAC).

    step_rule/alpha/epsilon: `services.learner.step_size` (``kl``: ε nats of mean per-step KL per update,
    ε/√(1 + k) at a task's k-th update with epsilon_decay; ``fixed``: the paper's α per action row).
    learn_sigma: adapt σ (REINFORCE at the fixed rate alpha_sigma on log σ; eNAC inside its natural step).
    max_step: per-row norm cap of one θ step under ``fixed``. ridge: eNAC's regression ridge.
    initial: a new task's θ, ``zero`` or ``user`` (θ_u).
    transfer: naive transfer (docs/experiments.md, "Lifelong"): a new task starts from the θ of the task
    met last (``previous``) or the mean θ of every task so far (``mean``), as they stand when the new task
    is first asked for; ``none``, and the first task, start from `initial`. σ always starts at sigma_init.
    mirror: updates move only the mirror-symmetric weights (`services.policies.MIRROR_MASK`); the others
    keep what the task started with (0 for θ_u and θ = 0). Only the `dcos-omega` features have that form.
    features: the policy's feature map (`services/features.py`): `dcos-omega` (the paper's tasks) or `rich`
    (the task family, with `mirror = false`).
    start_baseline: subtract a baseline fitted on each trajectory's start state (`reinforce.advantages`;
    in eNAC, the start features join the regression's constant).
    parameter_sigma, pgpe_alpha, return_window, return_floor, pgpe_alpha_sigma: PGPE's initial σ_p, α, the
    returns s_R is the std of, the least s_R in return units, and σ_p's rate (0: fixed) (`pgpe.py`, eqs.
    P1-P3; docs/lifelong.md, "PGPE").
    cma_sigma, cma_population: CMA-ES's first step size σ₀ and population λ (0: its default) (`cma_es.py`);
    cma_other_variance: its first covariance C₀ along the weights outside `FeatureMap.controller_mask` (1
    along those; 1 everywhere is the tutorial's C₀ = I).
    """

    step_rule: Literal["fixed", "kl"] = "kl"
    alpha: tuple[float, float] = (1e-5, 1e-5)
    epsilon: float = 0.05
    epsilon_decay: bool = True
    alpha_sigma: float = 2e-4
    learn_sigma: bool = False
    sigma_init: tuple[float, float] = PG_SIGMA  # (m/s, rad/s)
    sigma_min: float = 0.02
    sigma_max: float = 1.0
    # γ = 1: success comes after 25-70 steps, and γ = 0.9 would shrink its +100 to under 7 against the motion
    # cost, making "stand still" nearly optimal; the paper's tables report undiscounted returns too.
    gamma: float = 1.0
    batch_size: int = 10  # 30 updates in 300 trajectories (docs/learning.md, "Exploration")
    max_step: float = 0.25
    ridge: float = 1e-6
    initial: Literal["zero", "user"] = "zero"
    transfer: Literal["none", "previous", "mean"] = "none"
    mirror: bool = True
    start_baseline: bool = False
    features: str = DEFAULT_FEATURES
    # PGPE (pgpe.py): σ_p of the perturbation of θ (or of a code), its step α and the returns s_R is taken over.
    # σ_p = 0.1: from θ_u on ten family tasks 0.05, 0.1, 0.15 and 0.3 ended at 69%, 93%, 82% and 68%
    # (docs/lifelong.md, "PGPE"); larger draws knock solved tasks off, smaller ones never find the hard ones.
    parameter_sigma: float = 0.1
    pgpe_alpha: float = 0.3
    return_window: int = 20
    return_floor: float = 10.0
    pgpe_alpha_sigma: float = 0.1
    # CMA-ES (cma_es.py): its first step size σ₀ (in θ's units; a generation's candidates are θ + σ A z) and
    # its population λ (0: the tutorial's 4 + ⌊3 ln d⌋).
    cma_sigma: float = 0.5
    cma_population: int = 0
    cma_other_variance: float = 1.0

    def __post_init__(self) -> None:
        StepRule(self.step_rule, tuple(self.alpha), self.epsilon)  # names the bad field
        if not 0.0 < self.gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1], got {self.gamma}")
        if self.batch_size < 2:
            raise ValueError(f"batch_size must be >= 2 (the baseline needs a batch), got {self.batch_size}")
        if not (len(self.sigma_init) == N_ACTIONS and 0 < self.sigma_min <= min(self.sigma_init)):
            raise ValueError(f"need 0 < sigma_min <= sigma_init <= sigma_max, got sigma_init={self.sigma_init}")
        if max(self.sigma_init) > self.sigma_max:
            raise ValueError(f"need sigma_init <= sigma_max, got {self.sigma_init} > {self.sigma_max}")
        if self.transfer not in TRANSFERS:
            raise ValueError(f"transfer must be one of {', '.join(TRANSFERS)}, got {self.transfer!r}")
        if self.initial not in INITIAL_POLICIES:
            raise ValueError(f"initial must be one of {', '.join(INITIAL_POLICIES)}, got {self.initial!r}")
        if not (0 < self.parameter_sigma <= 10 and self.pgpe_alpha > 0 and self.return_window >= 2):
            raise ValueError("need 0 < parameter_sigma <= 10, pgpe_alpha > 0 and return_window >= 2, got "
                             f"{self.parameter_sigma}, {self.pgpe_alpha}, {self.return_window}")  # fmt: skip
        if not (self.return_floor >= 0 and self.pgpe_alpha_sigma >= 0):
            raise ValueError(f"need return_floor >= 0 and pgpe_alpha_sigma >= 0, got {self.return_floor}, "
                             f"{self.pgpe_alpha_sigma}")  # fmt: skip
        if not (0 < self.cma_sigma <= 10 and (self.cma_population == 0 or self.cma_population >= 2)):
            raise ValueError(f"need 0 < cma_sigma <= 10 and cma_population 0 (the default) or >= 2, got "
                             f"{self.cma_sigma}, {self.cma_population}")  # fmt: skip
        if not 0 < self.cma_other_variance <= 1:
            raise ValueError(f"need 0 < cma_other_variance <= 1, got {self.cma_other_variance}")
        if self.alpha_sigma < 0 or self.max_step <= 0 or self.ridge < 0:
            raise ValueError("need alpha_sigma >= 0, max_step > 0 and ridge >= 0")
        if self.mirror and feature_map(self.features).mirror_mask is None:  # (an unknown name is refused here)
            raise ValueError(f"mirror: the {self.features} features have no mirror-symmetric form; set mirror = false")

    @property
    def feature_map(self) -> FeatureMap:
        return feature_map(self.features)

    @property
    def step(self) -> StepRule:
        return StepRule(self.step_rule, tuple(self.alpha), self.epsilon)

    def at_update(self, k: int) -> PGConfig:
        """The settings of a task's k-th update (k = 0, 1, ...): ε/√(1 + k) with epsilon_decay (eq. S2)."""
        return replace(self, epsilon=self.epsilon / math.sqrt(1 + k)) if self.epsilon_decay and k else self

    @classmethod
    def from_dict(cls, values: dict, defaults: PGConfig | None = None) -> PGConfig:
        """A PGConfig from JSON/TOML values (lists become tuples) over `defaults` (the field defaults if
        None); an unknown key is a ValueError naming it."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown policy-gradient setting(s) {unknown}; known: {', '.join(sorted(known))}")
        return replace(defaults or cls(), **{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})

    def as_dict(self) -> dict:
        return asdict(self)


def lifelong_config_from_dict(cls: type, values: dict, what: str):
    """A lifelong learner's config `cls` (its own fields and `pg`, the base learner's PGConfig) from JSON/TOML
    values; an unknown key is a ValueError naming it and the known ones (`what`: the learner's name)."""
    values = dict(values)
    pg = PGConfig.from_dict(values.pop("pg", {}))
    known = {f.name for f in fields(cls)} - {"pg"}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValueError(f"unknown {what} setting(s) {unknown}; known: {', '.join(sorted(known))}, pg")
    return cls(pg=pg, **values)


def refusal(params: PolicyParams, fmap: FeatureMap) -> str | None:
    """Why another learner's policy cannot start a task of ours (on `fmap`), or None if it fits."""
    if params.theta is None:
        return f"{params.algorithm} policy of task {params.task_index} has no theta (a Q table does not carry over)"
    if (params.features or DEFAULT_FEATURES) != fmap.name or params.theta.shape != (N_ACTIONS, fmap.n):
        return (
            f"theta of shape {params.theta.shape} on features {params.features!r} does not fit "
            f"{fmap.name} ({N_ACTIONS}, {fmap.n})"
        )
    if not np.all(np.isfinite(params.theta)):
        return "theta is not finite"
    if params.sigma is not None and (np.shape(params.sigma) != (N_ACTIONS,) or np.any(np.asarray(params.sigma) <= 0)):
        return f"sigma must be {N_ACTIONS} positive stds, got {np.asarray(params.sigma).tolist()}"
    return None


def adoptable_theta(params: PolicyParams, fmap: FeatureMap) -> tuple[np.ndarray, np.ndarray] | None:
    """(θ, σ) of another PG learner's policy in our feature space, or None if it does not fit (`refusal`)."""
    if refusal(params, fmap) is not None:
        return None
    sigma = np.array(SIGMA_DEFAULT) if params.sigma is None else np.asarray(params.sigma, dtype=np.float64)
    return np.array(params.theta), sigma.copy()


class GaussianTasks:
    """Per-task Gaussian policies, the batch in progress and the user's cloning statistics."""

    def __init__(self, config: PGConfig):
        self.config = config
        self.policies: dict[int, GaussianLinearPolicy] = {}
        self.batches: dict[int, Batch] = {}
        self.user_data: dict[int, CloningStats] = {}
        self.updates: dict[int, int] = {}

    def initial_theta(self) -> np.ndarray:
        """A new task's θ: `initial`, or with `transfer` the previous task's θ or the mean θ so far."""
        if self.policies and self.config.transfer == "previous":
            return next(reversed(self.policies.values())).theta.copy()
        if self.policies and self.config.transfer == "mean":
            return np.mean([p.theta for p in self.policies.values()], axis=0)
        fmap = self.config.feature_map
        return fmap.embed(THETA_USER) if self.config.initial == "user" else np.zeros((N_ACTIONS, fmap.n))

    def policy(self, task: int) -> GaussianLinearPolicy:
        """The policy the agent runs on `task` (`initial` until it has one)."""
        if task not in self.policies:
            self.policies[task] = self._policy(self.initial_theta(), np.array(self.config.sigma_init))
        return self.policies[task]

    def _policy(self, theta: np.ndarray, sigma: np.ndarray) -> GaussianLinearPolicy:
        return GaussianLinearPolicy(theta, sigma, features=self.config.features)

    def observe(
        self,
        task: int,
        episode: tuple[np.ndarray, np.ndarray, np.ndarray],
        from_user: bool,
        update: Callable[[GaussianLinearPolicy, Batch], GaussianLinearPolicy],
    ) -> bool:
        """Take one episode (inputs, actions, rewards); a full batch calls `update`. True if θ changed."""
        inputs, actions, rewards = episode
        if from_user:
            stats = self.user_data.setdefault(task, CloningStats(self.config.features))
            stats.add(inputs[: len(rewards)], actions)
            self.policies[task] = self._policy(stats.theta(), self.policy(task).sigma.copy())
            return True
        batch = self.batches.setdefault(task, [])
        batch.append(episode)
        if len(batch) < self.config.batch_size:
            return False
        self.policies[task] = update(self.policy(task), batch)
        self.batches[task] = []
        self.updates[task] = self.updates.get(task, 0) + 1
        return True

    def adopt(self, params: PolicyParams) -> bool:
        found = adoptable_theta(params, self.config.feature_map)
        if found is None:
            return False
        self.policies[params.task_index] = self._policy(*found)
        return True

    def state_dict(self) -> tuple[dict, dict[str, np.ndarray]]:
        arrays = {
            **ps.pack_task_arrays("theta", {t: p.theta for t, p in self.policies.items()}),
            **ps.pack_task_arrays("sigma", {t: p.sigma for t, p in self.policies.items()}),
            **ps.pack_episode_lists("batch", self.batches),
            **ps.pack_cloning(self.user_data),
        }
        meta = {
            "config": self.config.as_dict(),
            "updates": {str(t): n for t, n in self.updates.items()},
            "order": list(self.policies),  # the order tasks were met in: `transfer` reads it
        }
        return meta, arrays

    @classmethod
    def from_state(cls, meta: dict, arrays: dict[str, np.ndarray]) -> GaussianTasks:
        store = cls(PGConfig.from_dict(meta["config"]))
        thetas, sigmas = ps.unpack_task_arrays("theta", arrays), ps.unpack_task_arrays("sigma", arrays)
        order = meta.get("order", sorted(thetas))
        store.policies = {t: store._policy(thetas[t], sigmas[t]) for t in order}
        store.batches = ps.unpack_episode_lists("batch", arrays, 3)
        store.user_data = ps.unpack_cloning(arrays, store.config.features)
        store.updates = {int(t): n for t, n in meta["updates"].items()}
        return store


class GaussianPGLearner:
    """The learner interface (`algorithms.py`) over a `GaussianTasks` store; REINFORCE and eNAC subclass
    it with their `name` and `update` (one level, no more)."""

    name: ClassVar[str]
    on_policy: ClassVar[bool] = True  # learns only from episodes of its newest policy (core.py)
    default_config: ClassVar[PGConfig] = PGConfig()

    def __init__(self, config: PGConfig | None = None):
        self.config = config or self.default_config
        self.tasks = GaussianTasks(self.config)

    @staticmethod
    def update(policy: GaussianLinearPolicy, batch: Batch, config: PGConfig) -> GaussianLinearPolicy:
        raise NotImplementedError

    @property
    def feature_map(self) -> FeatureMap:
        return self.config.feature_map

    def policy(self, task: int) -> GaussianLinearPolicy:
        """The policy the agent runs on `task`."""
        return self.tasks.policy(task)

    def observe(
        self, task: int, states: np.ndarray, actions: np.ndarray, rewards: np.ndarray, from_user: bool = False
    ) -> bool:
        """Take one episode; returns True when the task's policy changed."""
        episode, k = (states, actions, rewards), self.tasks.updates.get(task, 0)
        return self.tasks.observe(task, episode, from_user, lambda p, b: self.update(p, b, self.config.at_update(k)))

    def consume(self, trajectory: Trajectory) -> list[int]:
        return consume_continuous(self.observe, trajectory, self.config.feature_map)

    def policy_params(self, task: int, version: int) -> PolicyParams:
        return gaussian_params(self.name, task, version, self.policy(task))

    def known_tasks(self) -> list[int]:
        return sorted(self.tasks.policies)

    def buffered_steps(self) -> int:
        """Steps held in batches not yet full, over every task (the core bounds it)."""
        return sum(len(rewards) for batch in self.tasks.batches.values() for _, _, rewards in batch)

    def adopt(self, params: PolicyParams) -> bool:
        """Start a task from another PG learner's policy (θ, σ)."""
        return self.tasks.adopt(params)

    def state_dict(self) -> tuple[dict, dict[str, np.ndarray]]:
        return self.tasks.state_dict()

    @classmethod
    def from_state(cls, meta: dict, arrays: dict[str, np.ndarray]):
        learner = cls()
        learner.tasks = GaussianTasks.from_state(meta, arrays)
        learner.config = learner.tasks.config
        return learner


def consume_continuous(observe, trajectory: Trajectory, fmap: FeatureMap, pgpe: bool = False) -> list[int]:
    """The PG learners' `consume`: a continuous episode's inputs on `fmap`, actions and rewards go to
    `observe` (user episodes to cloning; with `pgpe`, its z as `noise`); F/L/R episodes carry no
    Gaussian-policy actions. Returns the task if its policy changed. ValueError for a trajectory without
    the readings `fmap` needs."""
    t = trajectory
    if t.mode != "continuous":
        return []
    inputs = fmap.trajectory_inputs(t)
    extra = {"noise": t.parameter_noise} if pgpe else {}
    changed = observe(t.task_index, inputs, t.actions, t.rewards, from_user=t.policy_source == "user", **extra)
    return [t.task_index] if changed else []
