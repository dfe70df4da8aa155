"""LPG-FTW's model (Mendez, Wang & Eaton, NeurIPS 2020): a shared basis L that later tasks search in, and
its once-per-task update from a second-order expansion of the task's objective (docs/lifelong.md).

| symbol | shape          | meaning                                                                   |
|--------|----------------|---------------------------------------------------------------------------|
| θ⁽ᵗ⁾   | (d,)           | task t's policy weights, vec θ action-major (all of v_l's weights first)  |
| L      | (d, k)         | shared basis; column j is the first k tasks' j-th                         |
| s⁽ᵗ⁾   | (k,)           | task t's code: θ⁽ᵗ⁾ = L s⁽ᵗ⁾ (e_j for the task that made column j)         |
| H⁽ᵗ⁾   | (d, d)         | curvature of the task's objective at θ⁽ᵗ⁾ (PSD, `gaussian_hessian`)        |
| g⁽ᵗ⁾   | (d,)           | gradient of the same objective at θ⁽ᵗ⁾ (`surrogate_gradient`)             |
| A, b   | (dk, dk), (dk,)| running sums Σ_t (s sᵀ)⊗H and Σ_t s⊗(H θ + g) over the tasks folded in    |
| μ, λ   | scalars        | L1 weight on s, ridge on L                                                |

Training a task in the basis (L fixed): the score of θ = L s in s's coordinates is Lᵀ ψ_θ, so the base
learner's update runs on

    ψ_s,i = Lᵀ vec ψ_θ,i                                                         (eq. F1)

(REINFORCE: g_s = the baselined mean of ψ_s R; eNAC: the compatible regression on ψ_s), and its step length
is the step rule's in θ space, where the KL is: η from Δθ = L Δs (`step_size.py`, eq. S1). The L1 term
−μ‖s‖₁ of the paper's objective is applied as its proximal step, s ← soft(s, η μ)        (eq. F2)

Folding a task in, once it is trained (the L-update):

    −J(L s) ≈ −J(θ) − gᵀ(L s − θ) + ½ (L s − θ)ᵀ H (L s − θ)                      (eq. F3)
    A += (s sᵀ) ⊗ H,   b += s ⊗ (H θ + g)        (replacing the task's earlier terms, never twice)  (eq. F4)
    vec L = (A/T + λ I)⁻¹ b/T      (from the (k+1)-th task on; column j is θ of task j before)      (eq. F5)

Dropping g (`gradient_term = False`) leaves PG-ELLA's update with α = θ: the gradient term is what lets
the update move L s along the direction the task still improves in. sarl takes H and g from one objective,
the reward-weighted log-likelihood of the task's last session that PG-ELLA's Γ is already the curvature of,
so the two have one scale; then H θ + g = H θ̂, θ̂ the reward-weighted regression of the session's sampled
actions: one EM step of policy search (docs/lifelong.md, "LPG-FTW in sarl").

With a residual (`LPGFTWConfig.residual`, docs/lifelong.md, "LPG-FTW's residual"):

    θ⁽ᵗ⁾ = L s⁽ᵗ⁾ + r⁽ᵗ⁾,  r⁽ᵗ⁾ outside span(L)                                      (eq. F6)
    s⁽ᵗ⁾ = argmin_s (θ⁽ᵗ⁾ − L s)ᵀ H (θ⁽ᵗ⁾ − L s), before the task's fold                  (eq. F7)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from services.learner.descriptors import check_map
from services.learner.enac import compatible_regression
from services.learner.gaussian_pg import LIFELONG_BASES, Batch, PGConfig, lifelong_config_from_dict
from services.learner.pg_ella_basis import gaussian_hessian, mat, reward_weights, to_theta, vec
from services.learner.reinforce import advantages, baselined_mean, discounted_return, score, start_features
from services.learner.step_size import step_scale

#: How a folded task weighs in the zero-shot map (`LPGFTWConfig.zero_shot_weights`).
ZERO_SHOT_WEIGHTS = ("equal", "success")
#: Which tasks enter L (`LPGFTWConfig.fold`).
FOLDS = ("task", "solved")


@dataclass(frozen=True)
class LPGFTWConfig:
    """k: columns of L (one per first task); mu: L1 weight on s; lam: ridge on L; base: the base learner;
    pg: its settings (its batch_size is the session size); gradient_term: keep g in the L-update (eq. F4;
    without it, PG-ELLA's update with α = θ); normalize_hessian: scale each task's H (and g) to
    trace/d = 1; update_tasks: after this many tasks L is frozen (None: never); zero_shot: start a later task
    from its descriptor when it has one (descriptors.py); zero_shot_map: how the code comes from the
    descriptor (``regression``, or TaDeLL's ``dictionary``), with its ridge and the dictionary's L1 weight;
    zero_shot_weights: ``equal``, or ``success``: each folded task weighs in the zero-shot map (and the
    mean code) by the success rate of its last 10 learned episodes (`lpg_ftw.RECENT`), so a task whose search failed
    does not pull a new task's start toward a code that solved nothing;
    outside_sigma: with base = pgpe, a basis task also perturbs θ outside L's span, at this fraction of σ_p:
    its code's step ignores those directions, but its L-update sees them, so L can turn toward what the
    first k tasks did not span (0: the search stays in the span, and so does L);
    residual: with outside_sigma, a basis task also steps those directions, into its own residual r⁽ᵗ⁾
    outside L's span: θ⁽ᵗ⁾ = L s⁽ᵗ⁾ + r⁽ᵗ⁾ (eq. F6). Its fold sees the whole θ it trained, and then r⁽ᵗ⁾ is
    what the new L leaves over, so the task keeps its trained policy (docs/lifelong.md, "The residual");
    fold: ``task``, every trained task is folded into L when it ends (the paper's); ``solved``, only a task
    that met its criterion (`end_task(t, solved)`): a column only ever comes from a solved task (a failed one
    frees its column for the next), and a failed task keeps the θ it trained, outside L and the zero-shot map;
    fallback: a basis task whose criterion checks (`observe_check`) show no gain over two checks (the last
    two no better than the one before) leaves the span of L: it searches all of θ from the better of L s⁽ᵗ⁾
    and θ_u (by their check success), and once folded keeps what it trained as L s⁽ᵗ⁾ + r⁽ᵗ⁾ (eqs. F6-F7);
    fold_rollouts: the fold's data is this many fresh rollouts of the trained policy, which whoever ends the
    task runs and hands to `end_task` (the authors' fold; 0: the task's last session, sarl's departure for a
    learner that cannot ask for rollouts of its own);
    grow: the authors' basis, which grows from no column to k: while it has fewer than k columns, a task trains
    its code s over the columns there are together with a new column ε of its own, θ = L s + ε (a search of
    both, base = cma-es), and, once folded, ε becomes L's next column; later tasks search their code only
    (False: today's fixed k, the first k tasks' θ making the columns)."""

    k: int = 3
    mu: float = 1e-5
    lam: float = 1e-5
    base: str = "reinforce"
    pg: PGConfig = field(default_factory=PGConfig)
    gradient_term: bool = True
    normalize_hessian: bool = True
    update_tasks: int | None = None
    zero_shot: bool = True
    zero_shot_map: str = "regression"
    zero_shot_ridge: float = 1.0
    zero_shot_mu: float = 1e-3
    zero_shot_weights: str = "equal"
    outside_sigma: float = 0.0
    residual: bool = False
    fold: str = "task"
    fallback: bool = False
    fold_rollouts: int = 0
    grow: bool = False

    def __post_init__(self) -> None:
        if self.base not in LIFELONG_BASES:
            raise ValueError(f"base learner must be one of {', '.join(LIFELONG_BASES)}, got {self.base!r}")
        if self.k < 1 or self.mu < 0 or self.lam <= 0:
            raise ValueError(f"need k >= 1, mu >= 0 and lam > 0, got k={self.k}, mu={self.mu}, lam={self.lam}")
        check_map(self.zero_shot_map, "zero_shot_map")
        if self.fold not in FOLDS:
            raise ValueError(f"fold must be one of {', '.join(FOLDS)}, got {self.fold!r}")
        if self.zero_shot_weights not in ZERO_SHOT_WEIGHTS:
            raise ValueError(f"zero_shot_weights must be one of {', '.join(ZERO_SHOT_WEIGHTS)}, "
                             f"got {self.zero_shot_weights!r}")  # fmt: skip
        if not 0.0 <= self.outside_sigma <= 1.0:
            raise ValueError(f"outside_sigma must be in [0, 1], got {self.outside_sigma}")
        if self.residual and (self.base != "pgpe" or self.outside_sigma == 0.0):
            raise ValueError("residual needs base = pgpe and outside_sigma > 0 (its search outside L's span)")
        if self.grow and self.base != "cma-es":
            raise ValueError("grow needs base = cma-es (a search of a task's code and its new column together)")
        if self.fold_rollouts < 0:
            raise ValueError(f"fold_rollouts must be >= 0, got {self.fold_rollouts}")
        if self.update_tasks is not None and self.update_tasks < self.k:
            raise ValueError(f"update_tasks must be >= k ({self.k}) or None, got {self.update_tasks}")

    @classmethod
    def from_dict(cls, values: dict) -> LPGFTWConfig:
        return lifelong_config_from_dict(cls, values, "LPG-FTW")


def soft(x: np.ndarray, t: float) -> np.ndarray:
    """The proximal map of t‖·‖₁: shrink every entry toward 0 by t (eq. F2)."""
    return np.sign(x) * np.maximum(np.abs(x) - t, 0.0)


def surrogate_gradient(
    theta: np.ndarray, sigma: np.ndarray, features: list[np.ndarray], actions: list[np.ndarray], returns: np.ndarray
) -> np.ndarray:
    """g (d,): the gradient at θ (2, n) of (1/N) Σ_i w_i (1/H_i) Σ_h log π(a_h | s_h), w = `reward_weights`
    of the returns (N,): the objective whose negative Hessian is `gaussian_hessian` (unnormalized)."""
    w = reward_weights(returns)
    terms = zip(w, features, actions, strict=True)
    total = sum(wi * score(theta, sigma, f, a)[0] / max(len(f), 1) for wi, f, a in terms)
    return np.asarray(total, dtype=np.float64).reshape(-1) / len(features)


def expansion(
    theta: np.ndarray,
    sigma: np.ndarray,
    features: list[np.ndarray],
    actions: list[np.ndarray],
    returns: np.ndarray,
    gradient_term: bool = True,
    normalize: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """(H (d, d), H θ + g (d,)) of eq. F3 at θ (2, n) from one session; with `normalize` both are divided by
    trace(H)/d, as PG-ELLA's Γ is, so μ and λ mean the same on every task."""
    hessian = gaussian_hessian(features, returns, sigma, normalize=False)
    g = surrogate_gradient(theta, sigma, features, actions, returns) if gradient_term else np.zeros(len(hessian))
    scale = float(np.trace(hessian)) / len(hessian) if normalize else 1.0
    hessian, g = hessian / scale, g / scale
    return hessian, hessian @ np.asarray(theta, dtype=np.float64).reshape(-1) + g


class FTWBasis:
    """L, A, b and each folded task's terms; see the module docstring."""

    def __init__(self, d: int, k: int, lam: float = 1e-5):
        if not (d >= 1 and k >= 0 and lam > 0):
            raise ValueError(f"need d >= 1, k >= 0 and lam > 0, got d={d}, k={k}, lam={lam}")
        self.d, self.k, self.lam = d, k, lam
        self.L = np.zeros((d, k))
        self.A = np.zeros((d * k, d * k))
        self.b = np.zeros(d * k)
        self.terms: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}  # t -> (s, H, H θ + g)

    @property
    def T(self) -> int:
        """Tasks folded in."""
        return len(self.terms)

    def fold(self, task: int, s: np.ndarray, hessian: np.ndarray, target: np.ndarray, solve: bool = True) -> None:
        """Add task t's terms (eq. F4), replacing any it had, and re-solve L (eq. F5) if `solve`."""
        s, hessian, target = np.asarray(s, np.float64), np.asarray(hessian, np.float64), np.asarray(target, np.float64)
        if s.shape != (self.k,) or hessian.shape != (self.d, self.d) or target.shape != (self.d,):
            raise ValueError(f"need s ({self.k},), H ({self.d}, {self.d}), target ({self.d},); got "
                             f"{s.shape}, {hessian.shape}, {target.shape}")  # fmt: skip
        if not (np.all(np.isfinite(s)) and np.all(np.isfinite(hessian)) and np.all(np.isfinite(target))):
            raise ValueError("s, H and the target must be finite")
        if task in self.terms:
            old_s, old_h, old_target = self.terms[task]
            self.A -= np.kron(np.outer(old_s, old_s), old_h)
            self.b -= np.kron(old_s, old_target)
        self.A += np.kron(np.outer(s, s), hessian)  # eq. F4
        self.b += np.kron(s, target)
        self.terms[task] = (s.copy(), hessian.copy(), target.copy())
        if solve:
            T = self.T
            system = self.A / T + self.lam * np.eye(self.d * self.k)
            # eq. F5, kept in C order as a loaded checkpoint's is: the products then round alike
            self.L = np.ascontiguousarray(mat(np.linalg.solve(system, self.b / T), self.d, self.k))

    def grow(self, column: np.ndarray) -> None:
        """Append a column to L (`LPGFTWConfig.grow`): every folded task's code gains a 0 for it, so A and b
        gain a zero block each (vec L is column-major: the new column's block comes last)."""
        column = np.asarray(column, np.float64).reshape(self.d)
        n = self.d * self.k
        A, b = np.zeros((n + self.d, n + self.d)), np.zeros(n + self.d)
        A[:n, :n], b[:n] = self.A, self.b
        self.A, self.b, self.k = A, b, self.k + 1
        self.L = np.ascontiguousarray(np.column_stack((self.L, column)))
        self.terms = {t: (np.r_[s, 0.0], h, g) for t, (s, h, g) in self.terms.items()}

    def residual(self) -> float:
        """‖(A/T + λI) vec L − b/T‖: zero right after a solve (a check for tests)."""
        if self.T == 0:
            return 0.0
        system = self.A / self.T + self.lam * np.eye(self.d * self.k)
        return float(np.linalg.norm(system @ vec(self.L) - self.b / self.T))


def basis_step(
    L: np.ndarray, s: np.ndarray, sigma: np.ndarray, batch: Batch, config: LPGFTWConfig, pg: PGConfig
) -> np.ndarray:
    """One base-learner step on s (k,) from a session run with θ = L s (eqs. F1-F2); σ is not moved."""
    fmap = pg.feature_map
    features = [fmap(inputs[: len(rewards)]) for inputs, _, rewards in batch]
    theta = to_theta(L @ s)
    scores = [score(theta, sigma, f, a)[0] for f, (_, a, _) in zip(features, batch, strict=True)]
    psi = np.array([L.T @ psi_theta.reshape(-1) for psi_theta in scores])  # eq. F1
    returns = np.array([discounted_return(r, pg.gamma) for _, _, r in batch])
    if config.base == "reinforce":
        direction = baselined_mean(psi, advantages(batch, returns) if pg.start_baseline else returns)
    else:
        offset = start_features(batch) if pg.start_baseline else np.ones((len(batch), 1))
        direction = compatible_regression(psi, returns, offset, pg.ridge)[: len(s)]
    eta = float(step_scale(pg.step, to_theta(L @ direction), sigma, features)[0, 0])  # its KL is in θ space
    return soft(s + eta * direction, eta * config.mu)  # eq. F2


def weighted_code(L: np.ndarray, hessian: np.ndarray, theta: np.ndarray, ridge: float = 1e-6) -> np.ndarray:
    """argmin_s (θ − L s)ᵀ H (θ − L s) + ridge ‖s‖² (k,): the code of θ (d,) the fold's metric H (d, d)
    keeps closest (eq. F7)."""
    LH = L.T @ hessian
    return np.linalg.solve(LH @ L + ridge * np.eye(L.shape[1]), LH @ theta)
