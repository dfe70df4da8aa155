"""PG-ELLA's Algorithm 1 as a session loop over incoming trajectories (docs/pgella.md).

Per task t, trajectories arrive in sessions of `pg.batch_size`, and the base learner (`base`: REINFORCE or
eNAC) turns each into a step:

- user episodes (the paper's π_u schedule) are cloned into α⁽ᵗ⁾ (least squares on φ), as for REINFORCE;
- a new task's first session with a learned policy is its *exploratory batch*: it ran the basis's mean
  policy L s̄ (s̄ the mean code of the observed tasks); its base-learner step gives α and Γ, and
  s = encode(α, Γ), without updating L. The task is warm started at θ₀ = L s and α⁽ᵗ⁾ = θ₀;
- every later session: α⁽ᵗ⁾ ← α⁽ᵗ⁾ + one base-learner step on the session ("one run over the
  trajectories"), Γ⁽ᵗ⁾ at the session's states, then observe(t, α, Γ), which re-fits s⁽ᵗ⁾ and L.

Acting: the agent explores with α⁽ᵗ⁾ (the paper's choice); `theta(t)` = L s⁽ᵗ⁾ is the model's policy.

Zero-shot (`zero_shot`, TaDeLL; descriptors.py): a new task whose descriptor is known, once two observed
tasks have one, starts from θ̃ = L s̃ with s̃ from its descriptor, in place of the exploratory session: its
first session is already a step from θ̃. Descriptors come with the trajectories (`Trajectory.task_descriptor`)
or with a policy query (`zero_shot_params`, which records nothing). Without them nothing changes.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import ClassVar

import numpy as np

from schemas.messages import PolicyParams
from services.features import N_ACTIONS
from services.learner import persistence as ps
from services.learner.cma_es import Searches
from services.learner.descriptors import DESCRIPTOR_LENGTH, check_map, checked_descriptor, code_for
from services.learner.gaussian_pg import LIFELONG_BASES, PGConfig, adoptable_theta, lifelong_config_from_dict
from services.learner.lifelong_pg import BASE_LEARNERS, LifelongPGLearner
from services.learner.pg_ella_basis import PGELLA, SEEDINGS, TaskModel, gaussian_hessian, to_theta, to_vec
from services.learner.pgpe import exploring, search_size, theta_basis, theta_step
from services.learner.reinforce import discounted_return
from services.policies import THETA_USER, GaussianLinearPolicy, ParameterExploringPolicy, gaussian_params, with_latent

#: How a new task's exploratory session becomes its start (`PGELLALearner._warm_start_code`).
WARM_STARTS = ("step", "spread")
#: What a task left for another publishes (`PGELLAConfig.publish`).
PUBLISHES = ("model", "alpha")
#: When a task's (α, Γ) enters L (`PGELLAConfig.fold`).
FOLDS = ("session", "solved")


@dataclass(frozen=True)
class PGELLAConfig:
    """k: basis columns; mu: L1 weight on s; lam: ridge on L; base: the base learner; pg: its settings
    (its batch_size is the session size).

    warm_start: ``step`` encodes the mean policy plus one base-learner step (the code moves as far as
    that step); ``spread`` keeps the direction the encoded step takes in code space but makes it one
    standard deviation of the observed tasks' codes long (docs/pgella.md, "Warm starts").
    normalize_hessian: scale every Γ to trace/d = 1. seeding: `pg_ella.SEEDINGS`.
    observe_tasks: after this many distinct tasks L is frozen; later new tasks are only encoded.
    zero_shot: start a new task from its descriptor when it has one (descriptors.py); zero_shot_map: how
    the code comes from the descriptor (``regression``, or TaDeLL's ``dictionary``), with its ridge and the
    dictionary's L1 weight.
    publish: what a task publishes once a learned episode of another task has arrived (the task is left):
    ``model``, θ = L s⁽ᵗ⁾, the paper's policy and what Final measures, and a return to the task resumes its
    search from there; ``alpha``, its exploration policy α⁽ᵗ⁾ as while it was trained (before issue 38).
    fold: ``session``, every session's (α, Γ) is observed into L as it comes (the paper's Algorithm 1);
    ``solved``, a task enters L (and so the zero-shot map) only when `end_task` says it met its criterion,
    with its last session's (α, Γ); a task that did not keeps its own α, and L holds no failure.
    """

    k: int = 3
    mu: float = 1e-3
    lam: float = 1e-5
    base: str = "reinforce"
    pg: PGConfig = field(default_factory=PGConfig)
    warm_start: str = "step"
    normalize_hessian: bool = True
    seeding: str = "alpha"
    observe_tasks: int | None = None
    zero_shot: bool = True
    zero_shot_map: str = "regression"
    zero_shot_ridge: float = 1.0
    zero_shot_mu: float = 1e-3
    publish: str = "model"
    fold: str = "session"

    def __post_init__(self) -> None:
        if self.base not in LIFELONG_BASES:
            raise ValueError(f"base learner must be one of {', '.join(LIFELONG_BASES)}, got {self.base!r}")
        if self.k < 1 or self.mu < 0 or self.lam <= 0:
            raise ValueError(f"need k >= 1, mu >= 0 and lam > 0, got k={self.k}, mu={self.mu}, lam={self.lam}")
        if self.warm_start not in WARM_STARTS:
            raise ValueError(f"warm_start must be one of {', '.join(WARM_STARTS)}, got {self.warm_start!r}")
        if self.seeding not in SEEDINGS:
            raise ValueError(f"seeding must be one of {', '.join(SEEDINGS)}, got {self.seeding!r}")
        check_map(self.zero_shot_map, "zero_shot_map")
        if self.fold not in FOLDS:
            raise ValueError(f"fold must be one of {', '.join(FOLDS)}, got {self.fold!r}")
        if self.publish not in PUBLISHES:
            raise ValueError(f"publish must be one of {', '.join(PUBLISHES)}, got {self.publish!r}")
        if self.observe_tasks is not None and self.observe_tasks < 1:
            raise ValueError(f"observe_tasks must be >= 1 or None, got {self.observe_tasks}")

    @classmethod
    def from_dict(cls, values: dict) -> PGELLAConfig:
        return lifelong_config_from_dict(cls, values, "PG-ELLA")


class PGELLALearner(LifelongPGLearner):
    name: ClassVar[str] = "pg-ella"

    def __init__(self, config: PGELLAConfig | None = None):
        super().__init__(config or PGELLAConfig())
        c, fmap = self.config, self.config.pg.feature_map
        mask = fmap.mirror_mask.reshape(-1) if c.pg.mirror else None  # (PGConfig refuses a mirror without one)
        self.model = PGELLA(N_ACTIONS * fmap.n, c.k, c.mu, c.lam, c.seeding, mask)
        self.encoded: dict[int, np.ndarray] = {}  # codes of tasks met after L froze (observe_tasks)
        self.alpha: dict[int, np.ndarray] = {}  # exploration policy α⁽ᵗ⁾ (d,)
        self.warm_started: set[int] = set()
        self.current: int | None = None  # the task of the last learned episode
        self.left: set[int] = set()  # tasks left for another since their last learned episode
        self.unfolded: dict[int, np.ndarray] = {}  # fold = solved: Γ of the task's last session, until end_task

    # --------------------------------------------------------------------------------- policies

    @property
    def basis_shape(self) -> tuple[int, int]:
        """(d, k) of L."""
        return self.model.d, self.model.k

    def mean_policy(self) -> np.ndarray:
        """L s̄: the basis's average policy, the exploratory policy of a new task (zeros if T = 0)."""
        if self.model.T == 0:
            return np.zeros(self.model.d)
        s_bar = np.mean([m.s for m in self.model.tasks.values()], axis=0)
        return self.model.L @ s_bar

    def zero_shot_theta(self, descriptor: np.ndarray) -> np.ndarray | None:
        """θ̃ = L s̃ (d,) from a descriptor (eqs. Z1-Z4), None while fewer than two observed tasks have one."""
        codes = {t: m.s for t, m in self.model.tasks.items()}
        s = code_for(descriptor, self.descriptors, codes, self.config.zero_shot_ridge,
                     self.config.zero_shot_mu, self.config.zero_shot_map)  # fmt: skip
        return None if s is None else self.model.L @ s

    def _met(self, task: int) -> bool:
        """The task has a policy of its own: an α, a code in L, or an encoding against a frozen L."""
        return task in self.alpha or task in self.model.tasks or task in self.encoded

    def _zero_shot_start(self, task: int) -> np.ndarray | None:
        """A new task's zero-shot θ̃ when it applies (zero_shot on, its descriptor known), else None."""
        if not self.config.zero_shot or self._met(task) or task not in self.descriptors:
            return None
        return self.zero_shot_theta(self.descriptors[task])

    def acting_policy(self, task: int) -> GaussianLinearPolicy:
        """The policy the agent should run on `task` now: a task left for another (`publish = model`) runs
        its L s⁽ᵗ⁾."""
        if task in self.left and task in self.model.tasks:
            sigma = self.sigma.get(task, np.array(self.config.pg.sigma_init))
            return GaussianLinearPolicy(self.theta(task), sigma.copy(), features=self.config.pg.features)
        alpha = self.alpha.get(task)
        if alpha is None:
            alpha = self._zero_shot_start(task)
        if alpha is None and self.model.T == 0 and self.config.pg.initial == "user":
            alpha = to_vec(self.config.pg.feature_map.embed(THETA_USER))  # no basis yet: θ_u, as for the others
        if alpha is None:
            alpha = self.mean_policy()
        sigma = self.sigma.get(task, np.array(self.config.pg.sigma_init))
        return GaussianLinearPolicy(to_theta(alpha), sigma.copy(), features=self.config.pg.features)

    def published_policy(self, task: int) -> GaussianLinearPolicy | ParameterExploringPolicy:
        """What the agent runs: the acting policy, explored in θ with base = pgpe or cma-es."""
        policy, pg = self.acting_policy(task), self.config.pg
        if self.config.base == "cma-es":
            return self.searches.exploring(task, policy)
        if self.config.base != "pgpe":
            return policy
        p = self.perturbations
        return exploring(policy, p.sigma_of(task), p.mirror(task), theta_basis(pg))

    def theta(self, task: int) -> np.ndarray:
        """θ⁽ᵗ⁾ = L s⁽ᵗ⁾ as (2, n) (for a task met after L froze, s is its latest encoding)."""
        if task in self.encoded:
            return to_theta(self.model.L @ self.encoded[task])
        return to_theta(self.model.theta(task))

    def modelled_tasks(self) -> list[int]:
        """Tasks with a code s⁽ᵗ⁾: observed into L, or encoded against a frozen L."""
        return sorted(set(self.model.tasks) | set(self.encoded))

    # -------------------------------------------------------------------------------- sessions

    def _clone(self, task: int, alpha: np.ndarray) -> None:
        self.alpha[task] = alpha
        self.warm_started.add(task)  # the user policy is its start

    def _search_size(self, task: int) -> int:
        return search_size(self.config.pg)

    def _search_mean(self, task: int) -> tuple[np.ndarray, str]:
        return self.acting_policy(task).theta, "theta"

    def _before_learned(self, trajectory) -> list[int]:
        """With `publish = model`: a learned episode of another task leaves the last one, which then publishes
        L s⁽ᵗ⁾; one of a task left resumes it from there (α⁽ᵗ⁾ = L s⁽ᵗ⁾: that is what the episode ran)."""
        task, changed = trajectory.task_index, []
        if self.config.publish != "model":
            return changed
        if self.current is not None and self.current != task and self.current in self.model.tasks:
            self.left.add(self.current)
            changed.append(self.current)
        if task in self.left:
            self.alpha[task] = to_vec(self.theta(task))
            self.left.discard(task)
            self.perturbations.reset(task)
            self.sessions.pop(task, None)  # (episodes of α before it was left)
        self.current = task
        return changed

    def _step(
        self, policy: GaussianLinearPolicy, batch: list, k: int = 0, task: int | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One base-learner step (the task's k-th) from `policy` on `batch`: (α (d,), Γ (d, d), σ (2,)).
        PGPE's step (eq. P1) reads the session's z, which `task`'s perturbations hold."""
        pg = self.config.pg
        if self.config.base == "pgpe":
            returns = np.array([discounted_return(r, pg.gamma) for _, _, r in batch])
            stepped = replace(policy, theta=theta_step(policy, pg, self.perturbations, task, returns))
        elif self.config.base == "cma-es":  # the generation the session was (eqs. C1-C5)
            stepped = replace(policy, theta=to_theta(self.searches.step(task)))
        else:
            stepped = BASE_LEARNERS[self.config.base](policy, batch, pg.at_update(k))
        features = [self.config.pg.feature_map(x[: len(r)]) for x, _, r in batch]
        mean_rewards = np.array([discounted_return(r, 1.0) / max(len(r), 1) for _, _, r in batch])
        hessian = gaussian_hessian(features, mean_rewards, stepped.sigma, normalize=self.config.normalize_hessian)
        return to_vec(stepped.theta), hessian, stepped.sigma

    def _session(self, task: int, batch: list) -> None:
        zero_shot = self._zero_shot_start(task)
        if zero_shot is not None:  # the session ran θ̃: it is the task's start, not an exploratory policy
            self.alpha[task] = zero_shot
            self.warm_started.add(task)
        k = self.updates.get(task, 0)
        alpha, hessian, self.sigma[task] = self._step(self.acting_policy(task), batch, k, task)
        self.updates[task] = k + 1
        if task not in self.warm_started and task not in self.model.tasks and self.model.T > 0:
            self.alpha[task] = self.model.L @ self._warm_start_code(alpha, hessian)  # L untouched
            self.warm_started.add(task)
            return
        self.alpha[task] = alpha
        self.warm_started.add(task)
        frozen = self.config.observe_tasks is not None and self.config.observe_tasks <= self.model.T
        if frozen and task not in self.model.tasks:
            self.encoded[task] = self.model.encode(alpha, hessian, self.encoded.get(task))
            return
        if self.config.fold == "solved":  # L waits for the task's verdict (`end_task`)
            self.unfolded[task] = hessian
            return
        self.model.observe(task, alpha, hessian)

    def feed(self, task: int, theta: np.ndarray, episodes: list) -> list[int]:
        """Take θ (2, n) as the task's trained policy without training it (the study's upper-bound arm, as
        `sarl basis` fits the experts' θ*): α⁽ᵗ⁾ = θ, Γ⁽ᵗ⁾ from `episodes` (Trajectories of the Gaussian policy at
        θ), observed into L. Returns the tasks whose policy changed."""
        fmap, pg = self.config.pg.feature_map, self.config.pg
        features = [fmap(fmap.trajectory_inputs(t)[: len(t.rewards)]) for t in episodes]
        returns = np.array([float(np.sum(t.rewards)) / max(len(t.rewards), 1) for t in episodes])
        hessian = gaussian_hessian(features, returns, np.array(pg.sigma_init), normalize=self.config.normalize_hessian)
        if episodes and episodes[0].task_descriptor and task not in self.descriptors:
            self.descriptors[task] = checked_descriptor(episodes[0].task_descriptor, DESCRIPTOR_LENGTH)
        self.alpha[task] = to_vec(theta)
        self.warm_started.add(task)
        self.model.observe(task, self.alpha[task], hessian)
        return self.modelled_tasks()

    def end_task(self, task: int, solved: bool) -> list[int]:
        """With fold = solved: a task that met its criterion enters L with its last session's (α, Γ); one that
        did not keeps its own α. Returns the tasks whose policy changed (those with a code, when L moved)."""
        hessian = self.unfolded.pop(task, None)
        if self.config.fold != "solved" or hessian is None or not solved:
            return []
        self.model.observe(task, self.alpha[task], hessian)
        return self.modelled_tasks()

    def _warm_start_code(self, alpha: np.ndarray, hessian: np.ndarray) -> np.ndarray:
        """s of a new task from its exploratory session's (α, Γ) (eq. 5; `PGELLAConfig.warm_start`)."""
        s = self.model.encode(alpha, hessian)
        codes = np.array([m.s for m in self.model.tasks.values()])
        if self.config.warm_start == "step" or len(codes) < 2:
            return s
        s_bar = codes.mean(axis=0)
        spread = np.cov(codes.T).reshape(self.model.k, self.model.k) + 1e-9 * np.eye(self.model.k)
        move = s - s_bar
        length = float(np.sqrt(move @ np.linalg.solve(spread, move)))  # Mahalanobis length of the step
        return s_bar + move / length if length > 1e-12 else s

    def warm_start(self, batch: list) -> np.ndarray:
        """θ₀ = L s (2, n) from one exploratory batch run with `mean_policy()`; L is not touched."""
        policy = GaussianLinearPolicy(
            to_theta(self.mean_policy()), np.array(self.config.pg.sigma_init), features=self.config.pg.features
        )
        alpha, hessian, _ = self._step(policy, batch)
        return to_theta(self.model.L @ self.model.encode(alpha, hessian))

    # ------------------------------------------------------------------ the learner interface

    def policy_params(self, task: int, version: int) -> PolicyParams:
        params = gaussian_params(self.name, task, version, self.published_policy(task))
        return with_latent(params, self.model.L, self.model.tasks[task].s if task in self.model.tasks
                           else self.encoded.get(task))  # fmt: skip

    def zero_shot_params(self, task: int, version: int, descriptor: tuple[float, ...]) -> PolicyParams:
        """The policy of `task` for an asker that knows its descriptor: θ̃ for a task never met (recording
        nothing), otherwise `policy_params`. ValueError for a bad descriptor."""
        m = checked_descriptor(descriptor, DESCRIPTOR_LENGTH)
        met = self._met(task) or task in self.descriptors  # (then its own descriptor gives its start)
        theta = None if met or not self.config.zero_shot else self.zero_shot_theta(m)
        if theta is None:
            return self.policy_params(task, version)
        pg = self.config.pg
        policy = GaussianLinearPolicy(to_theta(theta), np.array(pg.sigma_init), features=pg.features)
        if self.config.base == "pgpe":
            policy = exploring(policy, pg.parameter_sigma, None, theta_basis(pg))
        elif self.config.base == "cma-es":  # a fresh search's first generation there (nothing recorded)
            policy = Searches(pg).exploring(task, policy)
        return gaussian_params(self.name, task, version, policy)

    def known_tasks(self) -> list[int]:
        return sorted(set(self.alpha) | set(self.model.tasks))

    def adopt(self, params: PolicyParams) -> bool:
        """Start a task's exploration policy α⁽ᵗ⁾ from another PG learner's policy; the task's next
        session folds it into L."""
        found = adoptable_theta(params, self.config.pg.feature_map)
        if found is None:
            return False
        theta, sigma = found
        self.alpha[params.task_index], self.sigma[params.task_index] = to_vec(theta), sigma
        self.perturbations.reset(params.task_index)
        self.searches.restart(params.task_index)
        self.sessions.pop(params.task_index, None)
        self.warm_started.add(params.task_index)
        return True

    def state_dict(self) -> tuple[dict, dict[str, np.ndarray]]:
        m, (meta, arrays) = self.model, self._shared_state()
        arrays.update({
            "L": m.L,
            "A": m.A,
            "b": m.b,
            **ps.pack_task_arrays("model_alpha", {t: v.alpha for t, v in m.tasks.items()}),
            **ps.pack_task_arrays("model_hessian", {t: v.hessian for t, v in m.tasks.items()}),
            **ps.pack_task_arrays("model_s", {t: v.s for t, v in m.tasks.items()}),
            **ps.pack_task_arrays("alpha", self.alpha),
            **ps.pack_task_arrays("encoded", self.encoded),
            **ps.pack_task_arrays("unfolded", self.unfolded),
        })  # fmt: skip
        meta.update({"warm_started": sorted(self.warm_started), "model_order": list(m.tasks), "left": sorted(self.left),
                     "current": self.current})  # fmt: skip
        return meta, arrays

    @classmethod
    def from_state(cls, meta: dict, arrays: dict[str, np.ndarray]) -> PGELLALearner:
        learner = cls(PGELLAConfig.from_dict(meta["config"]))
        m = learner.model
        if arrays["L"].shape != (m.d, m.k):
            raise ValueError(f"L has shape {arrays['L'].shape}, expected {(m.d, m.k)}")
        m.L, m.A, m.b = arrays["L"].copy(), arrays["A"].copy(), arrays["b"].copy()
        alphas = ps.unpack_task_arrays("model_alpha", arrays)
        hessians, codes = ps.unpack_task_arrays("model_hessian", arrays), ps.unpack_task_arrays("model_s", arrays)
        m.tasks = {t: TaskModel(alphas[t], hessians[t], codes[t]) for t in meta["model_order"]}
        learner._restore_shared(meta, arrays)
        learner.alpha, learner.encoded = (
            ps.unpack_task_arrays("alpha", arrays),
            ps.unpack_task_arrays("encoded", arrays),
        )
        learner.warm_started = set(meta["warm_started"])
        learner.left, learner.current = set(meta.get("left", [])), meta.get("current")  # (older: none left)
        learner.unfolded = ps.unpack_task_arrays("unfolded", arrays)
        return learner
