"""LPG-FTW as a session loop over incoming trajectories (docs/lifelong.md; the model in lpg_ftw_basis.py).

Per task t, trajectories arrive in sessions of `pg.batch_size` (with base = cma-es, one generation of its
search), and each session is one base-learner step (`base`: REINFORCE, eNAC, PGPE or CMA-ES: a column task's
search is of θ, a basis task's of its code s, its directions L A):

- the first k tasks each make a column of L: θ⁽ᵗ⁾ is trained directly (s⁽ᵗ⁾ = e_j), starting from the
  mean θ of the tasks before it (the first from `pg.initial`);
- every later task is trained in the basis, L fixed: s⁽ᵗ⁾ starts at the mean code s̄ of the tasks folded
  in, and each session steps s (eqs. F1-F2);
- once a task is trained, it is folded into L (eqs. F3-F5) from its last session. In a stream of
  trajectories a task is done when a learned trajectory of another task arrives (`consume`), or when
  `end_task` says so (the experiments); with `update_tasks`, L stops changing after that many tasks.

Zero-shot (`zero_shot`, TaDeLL; descriptors.py): a later task whose descriptor is known starts from the code
its descriptor gives through the dictionary coupled to the folded tasks' codes, not from s̄; a policy query
that carries the descriptor of a task never met is answered with that start (`zero_shot_params`). The
descriptor enters the learner's state only with the task's trajectories (`Trajectory.task_descriptor`), so a
journal replay rebuilds it. Without descriptors (the paper's tasks, an old agent) nothing changes.

User episodes are cloned into θ⁽ᵗ⁾ (least squares on φ) and, for a basis task, projected onto L.
`theta(t)` is the policy the task has now: θ⁽ᵗ⁾ while a column task trains, L s⁽ᵗ⁾ otherwise, so a later
L-update moves it (what the study's Final measures).
"""

from __future__ import annotations

import copy
from typing import ClassVar

import numpy as np

from schemas.messages import PolicyParams, Trajectory
from services.features import N_ACTIONS
from services.learner import persistence as ps
from services.learner.cma_es import Searches
from services.learner.descriptors import DESCRIPTOR_LENGTH, checked_descriptor, code_for
from services.learner.gaussian_pg import Batch, adoptable_theta
from services.learner.lifelong_pg import BASE_LEARNERS, LifelongPGLearner
from services.learner.lpg_ftw_basis import FTWBasis, LPGFTWConfig, basis_step, expansion, soft, weighted_code
from services.learner.pg_ella_basis import to_theta, to_vec
from services.learner.pgpe import exploring, search_size, theta_basis, theta_step
from services.learner.reinforce import discounted_return
from services.policies import THETA_USER, GaussianLinearPolicy, ParameterExploringPolicy, gaussian_params, with_latent

#: With base = pgpe, a task is folded in from its last this many episodes (10 twins of the last sessions).
FOLD_EPISODES = 10
#: Over how many of a task's last learned episodes its success rate is taken (`zero_shot_weights`).
RECENT = 10


class LPGFTWLearner(LifelongPGLearner):
    name: ClassVar[str] = "lpg-ftw"

    def __init__(self, config: LPGFTWConfig | None = None):
        super().__init__(config or LPGFTWConfig())
        d = N_ACTIONS * self.config.pg.feature_map.n
        self.basis = FTWBasis(d, 0 if self.config.grow else self.config.k, self.config.lam)
        self.growth: dict[int, np.ndarray] = {}  # grow: ε (d,) of a task that will make L's next column
        self.column: dict[int, int] = {}  # the first k tasks: their column of L
        self.direct: dict[int, np.ndarray] = {}  # a column task's θ (d,) as trained
        self.codes: dict[int, np.ndarray] = {}  # s⁽ᵗ⁾ (k,) of every task met
        self.residuals: dict[int, np.ndarray] = {}  # r⁽ᵗ⁾ (d,) of a basis task (`residual`)
        self.starts: dict[int, np.ndarray] = {}  # θ (d,) adopted for a task not met yet
        self.last: dict[int, Batch] = {}  # each task's last session: the data of its fold
        self.pending: set[int] = set()  # trained since their last fold
        self.kept: set[int] = set()  # fold = solved: tasks that failed their criterion, each keeping its θ in `direct`
        self.full: set[int] = set()  # fallback: basis tasks that left L's span, searching θ (in `direct`)
        self.checks: dict[int, list[float]] = {}  # each task's criterion checks so far (`observe_check`)
        self.current: int | None = None  # the task of the last learned trajectory
        self.outcomes: dict[int, list[bool]] = {}  # the last RECENT learned episodes' successes, per task

    # --------------------------------------------------------------------------------- policies

    @property
    def basis_shape(self) -> tuple[int, int]:
        """(d, k) of L."""
        return self.basis.d, self.basis.k

    def _weights(self) -> dict[int, float] | None:
        """Per task, the weight of its code in the zero-shot map and the mean code (`zero_shot_weights`)."""
        if self.config.zero_shot_weights == "equal":
            return None
        return {t: float(np.mean(v)) for t, v in self.outcomes.items() if v}

    def _mean_code(self) -> np.ndarray:
        folded = {t: s for t, (s, _, _) in self.basis.terms.items()} or self.codes
        codes, weights = list(folded.values()), self._weights()
        if weights is None:
            return np.mean(codes, axis=0)
        w = np.array([weights.get(t, 0.0) for t in folded])
        return w @ np.array(codes) / w.sum() if w.sum() > 0 else np.mean(codes, axis=0)

    def _zero_shot_code(self, descriptor: np.ndarray) -> np.ndarray:
        """s̃ from a descriptor and the folded tasks that have one (eqs. Z1-Z3); s̄ with fewer than two."""
        folded = {t: s for t, (s, _, _) in self.basis.terms.items()}
        code = code_for(descriptor, self.descriptors, folded, self.config.zero_shot_ridge,
                     self.config.zero_shot_mu, self.config.zero_shot_map, self._weights())  # fmt: skip
        return self._mean_code() if code is None else code

    def _start_theta(self) -> np.ndarray:
        """A new task's θ (d,): the mean θ so far while columns remain (the first from `pg.initial`), then L s̄."""
        if len(self.column) >= self.config.k:
            return self.basis.L @ self._mean_code()
        if self.codes:
            return np.mean([self._theta_vec(t) for t in self.codes], axis=0)
        fmap = self.feature_map
        return to_vec(fmap.embed(THETA_USER) if self.config.pg.initial == "user" else np.zeros((N_ACTIONS, fmap.n)))

    def _theta_vec(self, task: int) -> np.ndarray:
        if task in self.kept or task in self.full:
            return self.direct[task]
        if task in self.growth:  # θ = L s + ε while its column grows
            return self.basis.L @ self.codes[task] + self.growth[task]
        if task in self.column and not self.config.grow and (task in self.pending or task not in self.basis.terms):
            return self.direct[task]
        if task in self.codes:
            return self.basis.L @ self.codes[task] + self.residuals.get(task, 0.0)  # eq. F6
        if task in self.starts:
            return self.starts[task]
        if self._zero_shot_applies(task):
            return self.basis.L @ self._zero_shot_code(self.descriptors[task])
        return self._start_theta()

    def _zero_shot_applies(self, task: int) -> bool:
        """A later task (the columns are made) whose descriptor is known, with zero-shot on."""
        return self.config.zero_shot and task in self.descriptors and len(self.column) >= self.config.k

    def theta(self, task: int) -> np.ndarray:
        """The task's policy weights (2, n) as they stand (see the module docstring)."""
        return to_theta(self._theta_vec(task))

    def acting_policy(self, task: int) -> GaussianLinearPolicy:
        sigma = self.sigma.get(task, np.array(self.config.pg.sigma_init))
        return GaussianLinearPolicy(self.theta(task), sigma.copy(), features=self.config.pg.features)

    def _in_basis(self, task: int) -> bool:
        """The task searches its code s (L fixed), not θ: it is not a column, and the columns are made."""
        if task in self.column:  # (grown, a column's task is L s like any other: it searches its code)
            return self.config.grow
        if task in self.kept or task in self.full or task in self.growth:
            return False
        return task in self.codes or len(self.column) >= self.config.k

    def _code_directions(self) -> np.ndarray:
        """B of a code search: Q (d, k), orthonormal with the span of L, so σ_p means a step of the same
        length in θ as in a search of θ itself, whatever the scale of L's columns; with `outside_sigma` ρ,
        [Q, ρ Q⊥] (d, d), Q⊥ an orthonormal basis of the rest."""
        rho = self.config.outside_sigma
        if rho == 0.0:
            return np.linalg.qr(self.basis.L)[0]
        full = np.linalg.qr(self.basis.L, mode="complete")[0]
        return full * np.r_[np.ones(self.config.k), np.full(self.basis.d - self.config.k, rho)]

    def _code_of(self, task: int) -> np.ndarray:
        """A basis task's code: its own, or the one `_meet` would give it (nothing recorded)."""
        if task in self.codes:
            return self.codes[task]
        if task in self.starts:
            return np.linalg.lstsq(self.basis.L, self.starts[task], rcond=None)[0]
        if self._zero_shot_applies(task):
            return self._zero_shot_code(self.descriptors[task])
        return self._mean_code()

    def published_policy(self, task: int) -> GaussianLinearPolicy | ParameterExploringPolicy:
        """What the agent runs: the acting policy; with base = pgpe or cma-es, explored in θ (a column task)
        or in the span of L (a basis task: with cma-es, a search of its code s, directions L A)."""
        policy, pg = self.acting_policy(task), self.config.pg
        if self.config.base == "cma-es":
            if self._in_basis(task):
                return self.searches.exploring_code(task, policy, self._code_of(task), self.basis.L)
            if self.config.grow and self._grows(task):
                mean, variances = self._growth_search(task)
                return self.searches.exploring_code(task, policy, mean, self._growth_directions(), variances)
            return self.searches.exploring(task, policy)
        if self.config.base != "pgpe":
            return policy
        basis = self._code_directions() if self._in_basis(task) else theta_basis(pg)
        p = self.perturbations
        return exploring(policy, p.sigma_of(task), p.mirror(task), basis)

    def _search_mean(self, task: int) -> tuple[np.ndarray, np.ndarray | str | None]:
        """base = cma-es: a column task searches θ, a basis task its code, a growing task [s; ε] (the task is
        met here, at its first learned episode, as its first session would meet it)."""
        self._meet(task)
        if task in self.growth:
            return self._growth_search(task)
        if self._in_basis(task):
            return self.codes[task], None
        return self.direct[task], "theta"

    def _grows(self, task: int) -> bool:
        """With grow: the task is (or, met now, would be) one that makes L's next column."""
        if task in self.growth:
            return True
        met = task in self.codes or task in self.kept or task in self.full
        return not met and len(self.column) < self.config.k

    def _growth_search(self, task: int) -> tuple[np.ndarray, np.ndarray]:
        """A growing task's search: its mean [s; ε] (its own, or what `_meet` would give it) and C₀'s diagonal
        (1 for the code, eq. C0's for ε)."""
        if task in self.growth:
            s, eps = self.codes[task], self.growth[task]
        else:
            s = self._growth_code()
            eps = self._start_theta() - self.basis.L @ s
        return np.r_[s, eps], np.r_[np.ones(self.basis.k), self.searches.first_variances().reshape(-1)]

    def _growth_directions(self) -> np.ndarray:
        """[L, I] (d, k + d): how a growing task's [s; ε] makes θ."""
        return np.column_stack((self.basis.L, np.eye(self.basis.d)))

    def _growth_code(self) -> np.ndarray:
        """A growing task's first code: the mean code of the folded tasks (none before the first column)."""
        return self._mean_code() if self.basis.k and (self.basis.terms or self.codes) else np.zeros(self.basis.k)

    def _search_size(self, task: int) -> int:
        if not self._in_basis(task):
            return search_size(self.config.pg)
        return self.basis.d if self.config.outside_sigma else self.config.k

    def _meet(self, task: int) -> None:
        """Give a new task its column (while fewer than k) or its code s̄ (or the projection of an adopted θ)."""
        if task in self.codes or task in self.kept:
            return
        theta0 = self.starts.pop(task, None)
        start = self._start_theta() if theta0 is None else theta0
        if self.config.grow and len(self.column) < self.config.k:  # it will make the next column: [s; ε]
            self.codes[task] = self._growth_code()
            self.growth[task] = start - self.basis.L @ self.codes[task]
        elif len(self.column) < self.config.k:
            j = self._free_column()
            self.column[task], self.codes[task], self.direct[task] = j, np.eye(self.config.k)[j], start
        elif theta0 is not None:
            self._code(task, theta0)
        elif self._zero_shot_applies(task):
            self.codes[task] = self._zero_shot_code(self.descriptors[task])
        else:
            self.codes[task] = self._mean_code()

    def _free_column(self) -> int:
        """The first column no task holds (a failed column task gives its column back, fold = solved)."""
        return min(set(range(self.config.k)) - set(self.column.values()))

    def _code(self, task: int, theta: np.ndarray) -> None:
        """Code θ for a basis task: the s whose L s is nearest θ (least squares), and with `residual` the
        rest as r, so that L s + r = θ."""
        self.codes[task] = np.linalg.lstsq(self.basis.L, theta, rcond=None)[0]
        if self.config.residual:
            self.residuals[task] = theta - self.basis.L @ self.codes[task]

    def _set_theta(self, task: int, theta: np.ndarray) -> None:
        self._meet(task)
        if task in self.growth:
            self.growth[task] = theta - self.basis.L @ self.codes[task]
        elif task in self.column or task in self.kept or task in self.full:
            self.direct[task] = theta
        else:
            self._code(task, theta)

    # -------------------------------------------------------------------------------- sessions

    def _clone(self, task: int, alpha: np.ndarray) -> None:
        self._set_theta(task, alpha)

    def _session(self, task: int, batch: Batch) -> None:
        self._meet(task)
        k = self.updates.get(task, 0)
        pg = self.config.pg.at_update(k)
        policy = self.acting_policy(task)
        if self.config.base == "pgpe":
            self._pgpe_session(task, policy, batch)
        elif self.config.base == "cma-es":  # the generation the session was (eqs. C1-C5): on θ, s or [s; ε]
            if task in self.growth:
                x, k = self.searches.step(task), self.basis.k
                self.codes[task], self.growth[task] = x[:k], x[k:]
            elif self._in_basis(task):
                self.codes[task] = self.searches.step(task)
            else:
                self.direct[task] = self.searches.step(task)
        elif not self._in_basis(task):  # a column task (or a kept or fallen-back one) trains θ itself
            stepped = BASE_LEARNERS[self.config.base](policy, batch, pg)
            self.direct[task], self.sigma[task] = to_vec(stepped.theta), stepped.sigma
        else:
            self.codes[task] = basis_step(self.basis.L, self.codes[task], policy.sigma, batch, self.config, pg)
        # the fold's data: the last session, or PGPE's last FOLD_EPISODES (a pair alone is too few)
        window = FOLD_EPISODES if self.config.base == "pgpe" else len(batch)
        self.last[task] = (self.last.get(task, []) + batch)[-window:] if task in self.pending else batch[-window:]
        self.updates[task] = k + 1
        self.pending.add(task)

    def _pgpe_session(self, task: int, policy: GaussianLinearPolicy, batch: Batch) -> None:
        """PGPE's step (eq. P1): on θ for a column task; on s for a basis task, Δs the code of Q Δz (eq. F2's
        shrinkage after it)."""
        pg = self.config.pg
        returns = np.array([discounted_return(r, pg.gamma) for _, _, r in batch])
        if not self._in_basis(task):
            self.direct[task] = to_vec(theta_step(policy, pg, self.perturbations, task, returns))
            return
        step = self.perturbations.step(task, returns, pg.pgpe_alpha, pg.return_floor, pg.pgpe_alpha_sigma)
        k, directions = self.config.k, self._code_directions()  # (z's first k entries are the span's)
        delta = np.linalg.lstsq(self.basis.L, directions[:, :k] @ step[:k], rcond=None)[0]
        self.codes[task] = soft(self.codes[task] + delta, pg.pgpe_alpha * self.config.mu)
        if self.config.residual:  # the rest steps r (eq. F6); without it, it only informs the L-update
            self.residuals[task] = self.residuals.get(task, 0.0) + directions[:, k:] @ step[k:]

    def end_task(
        self, task: int | None = None, solved: bool = True, rollouts: list[Trajectory] | None = None
    ) -> list[int]:
        """Fold a trained task (default: the current one) into L (eqs. F3-F5); with fold = solved, only if it
        met its criterion (`solved`), else it keeps the θ it trained (`_keep`). `rollouts`: fresh episodes of
        the trained policy, the fold's data in place of the task's last session (`fold_rollouts`). Returns
        the tasks whose policy changed (every task met when L was re-solved)."""
        task = self.current if task is None else task
        if task is None or task not in self.pending:
            return []
        if self.config.fold == "solved":
            if not solved:
                self._keep(task)
                return []
            self._admit(task)
        if task in self.growth:  # its ε becomes L's next column, its code [s; 1]
            self._grow(task)
        if task in self.full:  # it searched all of θ: coded in L with the rest as its residual (eq. F6)
            theta = self.direct.pop(task)
            self.full.discard(task)
            self.codes[task] = np.linalg.lstsq(self.basis.L, theta, rcond=None)[0]
            self.residuals[task] = theta - self.basis.L @ self.codes[task]
        theta, batch = self._theta_vec(task), self.last[task]  # while pending: the θ it trained
        if rollouts:
            fmap = self.feature_map
            batch = [(fmap.trajectory_inputs(t), t.actions, t.rewards) for t in rollouts]
        self.pending.discard(task)
        c, was_folded = self.config, task in self.basis.terms
        if c.update_tasks is not None and c.update_tasks <= self.basis.T and not was_folded:
            return []  # L is frozen: the task keeps what it trained
        fmap = self.feature_map
        features = [fmap(x[: len(r)]) for x, _, r in batch]
        returns = np.array([discounted_return(r, 1.0) / max(len(r), 1) for _, _, r in batch])
        sigma = self.sigma.get(task, np.array(c.pg.sigma_init))
        hessian, target = expansion(to_theta(theta), sigma, features, [a for _, a, _ in batch], returns,
                                    c.gradient_term, c.normalize_hessian)  # fmt: skip
        solve = (
            self.basis.T + (0 if was_folded else 1) > self.basis.k
        )  # once there are more tasks than columns (eq. F5)
        if task in self.residuals:  # the code that explains most of the trained θ, in H's metric (eq. F7)
            self.codes[task] = weighted_code(self.basis.L, hessian, theta)
        self.basis.fold(task, self.codes[task], hessian, target, solve)
        if solve and task in self.residuals:  # the task keeps what it trained; r is what L leaves over
            self.residuals[task] = theta - self.basis.L @ self.codes[task]
        if not solve:
            if task in self.column and not c.grow:  # column j is task j's θ until then (a basis task waits)
                self.basis.L[:, self.column[task]] = theta
            return []
        return sorted(self.codes)

    def feed(self, task: int, theta: np.ndarray, episodes: list[Trajectory]) -> list[int]:
        """Take θ (2, n) as the task's trained policy without training it (the study's upper-bound arm): the
        task is met with θ as its start (a column, a growing task's ε, or a basis task's code), and folded
        from `episodes` (Trajectories of the Gaussian policy at θ). Returns the tasks whose policy changed."""
        if episodes and episodes[0].task_descriptor and task not in self.descriptors:
            self.descriptors[task] = checked_descriptor(episodes[0].task_descriptor, DESCRIPTOR_LENGTH)
        self.starts[task] = to_vec(theta)
        self._meet(task)
        fmap = self.feature_map
        self.last[task] = [(fmap.trajectory_inputs(t), t.actions, t.rewards) for t in episodes]
        self.pending.add(task)
        self.current = task
        return self.end_task(task)

    def observe_check(self, task: int, success: float, user_success: float | None = None) -> list[int]:
        """A criterion check of the task's policy (its success rate on the check starts; `user_success`: θ_u's
        on the same starts). With `fallback`, a basis task whose last two checks gained nothing over the one
        before searches all of θ from then on, from the better of L s⁽ᵗ⁾ (its best check) and θ_u. Returns the
        tasks whose policy changed."""
        rates = self.checks.setdefault(task, [])
        rates.append(float(success))
        stalled = len(rates) >= 3 and max(rates[-2:]) <= rates[-3]
        if not (self.config.fallback and stalled and self._in_basis(task) and task in self.codes):
            return []
        theta_u = to_vec(self.feature_map.embed(THETA_USER))
        use_user = user_success is not None and user_success > max(rates)
        self.direct[task] = theta_u if use_user else self._theta_vec(task)
        self.full.add(task)
        self.perturbations.reset(task)
        self.sessions.pop(task, None)
        return [task]

    def _grow(self, task: int) -> None:
        """A growing task folded: L gains its ε as a column, every code a 0 for it, and its own code a 1."""
        eps = self.growth.pop(task)
        self.basis.grow(eps)
        for t in self.codes:
            self.codes[t] = np.r_[self.codes[t], 1.0 if t == task else 0.0]
        self.column[task] = self.basis.k - 1
        self.searches.restart(task)

    def _keep(self, task: int) -> None:
        """A task that failed its criterion: out of L's columns, codes and zero-shot map, with its θ as it is."""
        self.direct[task] = self._theta_vec(task)
        self.pending.discard(task)
        self.column.pop(task, None)
        self.codes.pop(task, None)
        self.residuals.pop(task, None)
        self.full.discard(task)
        self.growth.pop(task, None)
        self.kept.add(task)

    def _admit(self, task: int) -> None:
        """A kept task trained again and solved now: it takes a free column, or its code in L."""
        if task not in self.kept:
            return
        self.kept.discard(task)
        if len(self.column) < self.config.k:
            j = self._free_column()
            self.column[task], self.codes[task] = j, np.eye(self.config.k)[j]
        else:
            self._code(task, self.direct[task])

    # ------------------------------------------------------------------ the learner interface

    def _before_learned(self, trajectory: Trajectory) -> list[int]:
        """Its success joins the task's recent outcomes; a learned episode of another task than the last
        one's means that task is done: it is folded in (eqs. F3-F5)."""
        recent = self.outcomes.setdefault(trajectory.task_index, [])
        recent.append(bool(trajectory.success))
        del recent[:-RECENT]
        changed = []
        if self.current is not None and trajectory.task_index != self.current:
            changed = self.end_task(self.current)
        self.current = trajectory.task_index
        return changed

    def policy_params(self, task: int, version: int) -> PolicyParams:
        params = gaussian_params(self.name, task, version, self.published_policy(task))
        return with_latent(params, self.basis.L, self.codes.get(task))

    def zero_shot_params(self, task: int, version: int, descriptor: tuple[float, ...]) -> PolicyParams:
        """The policy of `task` for an asker that knows its descriptor: for a later task never met, θ̃ = L s̃
        (eq. Z4) without recording anything; otherwise `policy_params`. ValueError for a bad descriptor."""
        m = checked_descriptor(descriptor, DESCRIPTOR_LENGTH)
        met = task in self.codes or task in self.starts or task in self.descriptors or task in self.sessions
        if not self.config.zero_shot or met or len(self.column) < self.config.k:  # (a met task's own start
            return self.policy_params(task, version)  # holds: its descriptor, and PGPE's twin to run next)
        pg, folded = self.config.pg, self._folded()  # the start the task's first trajectory will give it
        theta = to_theta(folded.basis.L @ folded._zero_shot_code(m))
        policy = GaussianLinearPolicy(theta, np.array(pg.sigma_init), features=pg.features)
        if self.config.base == "pgpe":  # a basis task to be: its search is in the span of L
            policy = exploring(policy, pg.parameter_sigma, None, folded._code_directions())
        elif self.config.base == "cma-es":  # its code's first generation (on a copy: nothing recorded)
            policy = Searches(pg).exploring_code(task, policy, folded._zero_shot_code(m), folded.basis.L)
        return gaussian_params(self.name, task, version, policy)

    def _folded(self) -> LPGFTWLearner:
        """This learner with every task trained since its last fold folded (self unchanged): what a new
        task's start is made from. In a stream a task is folded at the first learned episode of another
        (`consume`), so a query for a task never met comes while the last one still waits; answering from
        the learner as it is would start the new task without the last one's knowledge, and not from the
        start its first trajectory then gives it."""
        if not self.pending:
            return self
        folded = copy.deepcopy(self)  # a few ms once per new task's query; nothing end_task does reaches self
        for task in sorted(self.pending):
            folded.end_task(task)
        return folded

    def known_tasks(self) -> list[int]:
        return sorted(set(self.codes) | set(self.starts))

    def adopt(self, params: PolicyParams) -> bool:
        """Start a task from another PG learner's policy: its θ (projected onto L for a basis task)."""
        found = adoptable_theta(params, self.feature_map)
        if found is None:
            return False
        theta, self.sigma[params.task_index] = to_vec(found[0]), found[1]
        self.perturbations.reset(params.task_index)
        self.searches.restart(params.task_index)
        self.sessions.pop(params.task_index, None)
        if params.task_index in self.codes:
            self._set_theta(params.task_index, theta)
        else:
            self.starts[params.task_index] = theta
        return True

    def state_dict(self) -> tuple[dict, dict[str, np.ndarray]]:
        b, (meta, arrays) = self.basis, self._shared_state()
        arrays.update({
            "L": b.L, "A": b.A, "b": b.b,
            **ps.pack_task_arrays("term_s", {t: v[0] for t, v in b.terms.items()}),
            **ps.pack_task_arrays("term_hessian", {t: v[1] for t, v in b.terms.items()}),
            **ps.pack_task_arrays("term_target", {t: v[2] for t, v in b.terms.items()}),
            **ps.pack_task_arrays("direct", self.direct), **ps.pack_task_arrays("code", self.codes),
            **ps.pack_task_arrays("residual", self.residuals), **ps.pack_task_arrays("start", self.starts),
            **ps.pack_task_arrays("growth", self.growth),
            **ps.pack_episode_lists("last", self.last),
            **ps.pack_task_arrays("outcomes", {t: np.array(v, bool) for t, v in self.outcomes.items()}),
        })  # fmt: skip
        column = {str(t): j for t, j in self.column.items()}
        meta.update({"column": column, "term_order": list(b.terms), "code_order": list(self.codes),
                     "pending": sorted(self.pending), "current": self.current, "kept": sorted(self.kept),
                     "full": sorted(self.full), "checks": {str(t): v for t, v in self.checks.items()}})  # fmt: skip
        return meta, arrays

    @classmethod
    def from_state(cls, meta: dict, arrays: dict[str, np.ndarray]) -> LPGFTWLearner:
        learner = cls(LPGFTWConfig.from_dict(meta["config"]))
        b = learner.basis
        if learner.config.grow:  # its columns so far
            b.k = arrays["L"].shape[1]
        if arrays["L"].shape != (b.d, b.k):
            raise ValueError(f"L has shape {arrays['L'].shape}, expected {(b.d, b.k)}")
        b.L, b.A, b.b = arrays["L"].copy(), arrays["A"].copy(), arrays["b"].copy()
        s, h, target = (ps.unpack_task_arrays(p, arrays) for p in ("term_s", "term_hessian", "term_target"))
        b.terms = {t: (s[t], h[t], target[t]) for t in meta["term_order"]}
        codes = ps.unpack_task_arrays("code", arrays)
        learner.codes = {t: codes[t] for t in meta["code_order"]}
        learner._restore_shared(meta, arrays)
        learner.residuals = ps.unpack_task_arrays("residual", arrays)
        learner.column = {int(t): j for t, j in meta["column"].items()}
        learner.direct, learner.starts = ps.unpack_task_arrays("direct", arrays), ps.unpack_task_arrays("start", arrays)
        learner.last = ps.unpack_episode_lists("last", arrays, 3)
        learner.pending, learner.current = set(meta["pending"]), meta["current"]
        learner.kept = set(meta.get("kept", []))  # (none in a checkpoint from before fold = solved)
        learner.full = set(meta.get("full", []))
        learner.growth = ps.unpack_task_arrays("growth", arrays)
        learner.checks = {int(t): list(v) for t, v in meta.get("checks", {}).items()}
        learner.outcomes = {t: a.tolist() for t, a in ps.unpack_task_arrays("outcomes", arrays).items()}
        return learner
