"""PG-ELLA (Bou Ammar, Eaton, Ruvolo, Taylor, ICML 2014): lifelong policy gradients with a shared basis.

Each task t has policy parameters θ⁽ᵗ⁾ = L s⁽ᵗ⁾, with L (d×k) shared by all tasks and s⁽ᵗ⁾ (k) sparse.
The equations, the choices made where the paper is silent and the bugs of public implementations
that this file avoids are in docs/pgella.md.

| symbol | shape   | meaning                                                                      |
|--------|---------|------------------------------------------------------------------------------|
| α⁽ᵗ⁾   | (d,)    | single-task policy-gradient solution of task t (vec θ, action-major)         |
| Γ⁽ᵗ⁾   | (d, d)  | Hessian of the Gaussian-policy surrogate at α⁽ᵗ⁾, PSD (`gaussian_hessian`)   |
| s⁽ᵗ⁾   | (k,)    | sparse code of task t                                                        |
| L      | (d, k)  | shared basis                                                                 |
| A, b   | (dk,dk),(dk,) | running sums Σ_t (s sᵀ)⊗Γ and Σ_t s⊗(Γα), over distinct tasks          |
| T      | int     | number of distinct tasks observed                                            |
| μ, λ   | scalars | L1 weight on s, ridge weight on L                                            |

observe(t, α, Γ):
  1. if t was seen: A -= (s sᵀ)⊗Γ_old, b -= s⊗(Γ_old α_old)  (replace, never duplicate); else T += 1
  2. reinitialize all-zero columns of L: the first one to α (the "first-k-tasks" start), or to the part
     of α the other columns miss (seeding="residual")
  3. s⁽ᵗ⁾ = argmin_s ||α - L s||²_Γ + μ||s||₁                                     (eq. 5, a Lasso)
  4. A += (s sᵀ)⊗Γ,  b += s⊗(Γα)
  5. vec L = (A/T + λ I)⁻¹ b/T   (vec stacks columns: Fortran order)               (eq. 6)
encode(α, Γ) solves step 3 against the current L and changes nothing.

The cost of observe is O(d³k³) for the solve, independent of T.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.features import N_ACTIONS


def to_vec(theta: np.ndarray) -> np.ndarray:
    """θ (2, n) -> α (d,), action-major (all of v_l's weights first)."""
    return np.asarray(theta, dtype=np.float64).reshape(-1)


def to_theta(alpha: np.ndarray) -> np.ndarray:
    """α (d,) -> θ (2, d / 2)."""
    return np.asarray(alpha, dtype=np.float64).reshape(N_ACTIONS, -1)


def vec(M: np.ndarray) -> np.ndarray:
    """Column-stacking vec (Fortran order)."""
    return M.reshape(-1, order="F")


def mat(v: np.ndarray, d: int, k: int) -> np.ndarray:
    """Inverse of vec."""
    return v.reshape(d, k, order="F")


def soft_threshold(x: float, t: float) -> float:
    return float(np.sign(x) * max(abs(x) - t, 0.0))


def lasso(
    Q: np.ndarray, q: np.ndarray, mu: float, s0: np.ndarray | None = None, tol: float = 1e-12, max_sweeps: int = 10_000
) -> np.ndarray:
    """argmin_s sᵀQs - 2qᵀs + μ||s||₁ by cyclic coordinate descent (exact 1-D minimizers).

    Equivalent to ||α - L s||²_Γ + μ||s||₁ with Q = LᵀΓL, q = LᵀΓα. Coordinates with Q_jj ≈ 0 (unused
    columns) are held at 0. Stops when a sweep moves no coordinate by more than `tol`.
    """
    k = len(q)
    s = np.zeros(k) if s0 is None else np.array(s0, dtype=np.float64)
    diag = np.diag(Q)
    scale = max(float(diag.max(initial=0.0)), 1e-300)
    for _ in range(max_sweeps):
        largest = 0.0
        for j in range(k):
            if diag[j] <= 1e-12 * scale:
                new = 0.0
            else:
                rho = q[j] - (Q[j] @ s - Q[j, j] * s[j])
                new = soft_threshold(rho, mu / 2.0) / Q[j, j]  # 1-D minimizer of Q_jj s² - 2 ρ s + μ|s|
            largest = max(largest, abs(new - s[j]))
            s[j] = new
        if largest <= tol * (1.0 + np.abs(s).max(initial=0.0)):
            break
    return s


def kkt_violation(Q: np.ndarray, q: np.ndarray, mu: float, s: np.ndarray) -> float:
    """Largest violation of the Lasso optimality conditions: for s_j ≠ 0, 2(q - Q s)_j = μ sign s_j;
    for s_j = 0, |2(q - Q s)_j| <= μ. Zero at the optimum."""
    g = 2.0 * (q - Q @ s)
    active = s != 0
    viol_active = np.abs(g[active] - mu * np.sign(s[active]))
    viol_zero = np.maximum(np.abs(g[~active]) - mu, 0.0)
    return float(max(viol_active.max(initial=0.0), viol_zero.max(initial=0.0)))


def reward_weights(returns: np.ndarray) -> np.ndarray:
    """w_i = (R_i - min R + ε) / mean(R - min R + ε): positive, in the returns' order, averaging 1."""
    R = np.asarray(returns, dtype=np.float64)
    w = R - R.min() + 1e-3 * (np.abs(R).max() + 1.0)
    return w / w.mean()


def gaussian_hessian(
    features: list[np.ndarray], returns: np.ndarray, sigma: np.ndarray, eig_floor: float = 1e-3, normalize: bool = True
) -> np.ndarray:
    """Γ for the Gaussian linear policy, block-diagonal over action dimensions (docs/pgella.md, "The Hessian").

    Γ = blockdiag_j σ_j⁻² (1/n) Σ_i w_i (1/H_i) Σ_h φ_h φ_hᵀ, with the positive weighting
    w_i = (R_i - min R + ε) / mean(R - min R + ε): the exact Hessian carries R(τ), which is not PSD for
    the paper's mixed-sign reward; this shift keeps the reward's ordering, is PSD, and averages to 1 so Γ
    has the scale of the Fisher matrix. Per-step averages (1/H_i) keep the scale independent of episode
    length. The result is symmetrized, eigenvalues are floored at `eig_floor`·λ_max, and (with
    `normalize`) scaled to trace(Γ)/d = 1 so μ and λ mean the same on every task; without it, a task
    whose return depends sharply on θ (small σ, far states) weighs more in L's fit.

    features: per trajectory (H_i, n) φ of the visited states; returns: (N,); sigma: (n_actions,).
    """
    w = reward_weights(returns)
    n_phi = features[0].shape[1]
    moment = sum(wi * (f.T @ f) / max(len(f), 1) for wi, f in zip(w, features, strict=True)) / len(features)
    blocks = [moment / s**2 for s in sigma]
    d = n_phi * len(sigma)
    gamma = np.zeros((d, d))
    for j, block in enumerate(blocks):
        gamma[j * n_phi : (j + 1) * n_phi, j * n_phi : (j + 1) * n_phi] = block
    gamma = (gamma + gamma.T) / 2.0
    vals, vecs = np.linalg.eigh(gamma)
    vals = np.maximum(vals, eig_floor * vals.max())
    gamma = (vecs * vals) @ vecs.T
    gamma = (gamma + gamma.T) / 2.0
    return gamma / (np.trace(gamma) / d) if normalize else gamma


def effective_rank(L: np.ndarray, tol: float = 1e-2) -> int:
    """Columns' worth of directions L spans: singular values above `tol` times the largest."""
    values = np.linalg.svd(L, compute_uv=False)
    return int(np.sum(values > tol * values.max())) if values.max(initial=0.0) > 0 else 0


def contribution(s: np.ndarray, alpha: np.ndarray, hessian: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One task's terms of the running sums: ((s sᵀ)⊗Γ, s⊗(Γα))."""
    return np.kron(np.outer(s, s), hessian), np.kron(s, hessian @ alpha)


#: How an empty column of L is seeded (`PGELLA._reinit_dead_columns`).
SEEDINGS = ("alpha", "residual")


@dataclass
class TaskModel:
    alpha: np.ndarray
    hessian: np.ndarray
    s: np.ndarray


class PGELLA:
    """The PG-ELLA model: basis L, running sums A and b, per-task (α, Γ, s). See the module docstring."""

    def __init__(
        self,
        d: int,
        k: int,
        mu: float = 1e-3,
        lam: float = 1e-5,
        seeding: str = "alpha",
        mask: np.ndarray | None = None,
    ):
        if not (d >= 1 and k >= 1):
            raise ValueError(f"need d >= 1 and k >= 1, got d={d}, k={k}")
        if mu < 0 or lam <= 0:
            raise ValueError(f"need mu >= 0 and lam > 0, got mu={mu}, lam={lam}")
        if seeding not in SEEDINGS:
            raise ValueError(f"seeding must be one of {', '.join(SEEDINGS)}, got {seeding!r}")
        self.d, self.k, self.mu, self.lam, self.seeding = d, k, mu, lam, seeding
        self.mask = np.ones(d) if mask is None else np.asarray(mask, dtype=np.float64).reshape(d)
        self._L = np.zeros((d, k))
        self.A = np.zeros((d * k, d * k))
        self.b = np.zeros(d * k)
        self.tasks: dict[int, TaskModel] = {}

    @property
    def T(self) -> int:
        """Distinct tasks observed."""
        return len(self.tasks)

    @property
    def L(self) -> np.ndarray:
        return self._L

    @L.setter
    def L(self, value: np.ndarray) -> None:
        value = np.array(value, dtype=np.float64)
        if value.shape != (self.d, self.k):
            raise ValueError(f"L must have shape {(self.d, self.k)}, got {value.shape}")
        self._L = value

    def _check(self, alpha: np.ndarray, hessian: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        alpha, hessian = np.asarray(alpha, np.float64).reshape(-1), np.asarray(hessian, np.float64)
        if alpha.shape != (self.d,) or hessian.shape != (self.d, self.d):
            raise ValueError(
                f"alpha must be ({self.d},) and hessian ({self.d}, {self.d}); got {alpha.shape} and {hessian.shape}"
            )
        if not (np.all(np.isfinite(alpha)) and np.all(np.isfinite(hessian))):
            raise ValueError("alpha and hessian must be finite")
        return alpha, hessian

    def encode(self, alpha: np.ndarray, hessian: np.ndarray, s0: np.ndarray | None = None) -> np.ndarray:
        """s = argmin ||α - L s||²_Γ + μ||s||₁ against the current L; L, A, b are left untouched."""
        alpha, hessian = self._check(alpha, hessian)
        GL = hessian @ self._L
        return lasso(self._L.T @ GL, GL.T @ alpha, self.mu, s0)

    def observe(self, task: int, alpha: np.ndarray, hessian: np.ndarray) -> np.ndarray:
        """Fold task t's (α, Γ) into the model (steps 1-5 of the module docstring); returns s⁽ᵗ⁾."""
        alpha, hessian = self._check(alpha, hessian)
        old = self.tasks.get(task)
        if old is not None:  # step 1: a revisit replaces its old contribution
            dA, db = contribution(old.s, old.alpha, old.hessian)
            self.A -= dA
            self.b -= db
        self.tasks[task] = TaskModel(alpha, hessian, np.zeros(self.k))  # T counts this task from now on
        self._reinit_dead_columns(alpha)  # step 2
        s = self.encode(alpha, hessian, None if old is None else old.s)  # step 3 (eq. 5)
        dA, db = contribution(s, alpha, hessian)  # step 4
        self.A += dA
        self.b += db
        self.tasks[task] = TaskModel(alpha, hessian, s)
        self._solve_L()  # step 5 (eq. 6)
        return s

    def remove(self, task: int) -> None:
        """Take a task's contribution out of A and b (T drops by one) and re-solve L. Removing the last
        task leaves the model as new (L, A, b zero), not with the L of a task it no longer has."""
        old = self.tasks.pop(task)
        if not self.tasks:
            self._L, self.A, self.b = np.zeros((self.d, self.k)), np.zeros_like(self.A), np.zeros_like(self.b)
            return
        dA, db = contribution(old.s, old.alpha, old.hessian)
        self.A -= dA
        self.b -= db
        self._solve_L()

    def _solve_L(self) -> None:
        """vec L = (A/T + λI)⁻¹ b/T (eq. 6)."""
        system = self.A / self.T + self.lam * np.eye(self.d * self.k)
        self._L = mat(np.linalg.solve(system, self.b / self.T), self.d, self.k)

    def _reinit_dead_columns(self, alpha: np.ndarray) -> None:
        """Seed the first all-zero column (step 2): with α ("alpha"), or ("residual") with the part of α
        the live columns do not span, so that tasks 2..k open new directions instead of near-copies of
        the first α (which leave L of effective rank 1)."""
        dead = np.flatnonzero(np.sum(self._L**2, axis=0) < 1e-10)  # by norm, not by sum
        scale = np.linalg.norm(alpha)
        if not len(dead) or scale == 0:
            return
        live = self._L[:, np.setdiff1d(np.arange(self.k), dead)]
        if self.seeding == "alpha" or live.shape[1] == 0:
            self._L[:, dead[0]] = alpha
            return
        self._L[:, dead[0]] = scale * self._new_direction(alpha, live)

    def _new_direction(self, alpha: np.ndarray, live: np.ndarray) -> np.ndarray:
        """A unit vector outside span(live), within the allowed coordinates (`mask`): α's residual if it
        has one of more than 1% of |α|, else the allowed axis the span covers least."""
        basis, _ = np.linalg.qr(live)
        residual = alpha - basis @ (basis.T @ alpha)
        if np.linalg.norm(residual) > 1e-2 * np.linalg.norm(alpha):
            return residual / np.linalg.norm(residual)
        axes = np.eye(self.d)[self.mask > 0]
        leftover = axes - (axes @ basis) @ basis.T
        best = leftover[np.argmax(np.linalg.norm(leftover, axis=1))]
        norm = np.linalg.norm(best)
        return best / norm if norm > 1e-9 else np.zeros(self.d)

    def theta(self, task: int) -> np.ndarray:
        """θ⁽ᵗ⁾ = L s⁽ᵗ⁾ (d,) for an observed task."""
        if task not in self.tasks:
            raise KeyError(f"task {task} has not been observed")
        return self._L @ self.tasks[task].s

    def gradient_of_L(self) -> np.ndarray:
        """∇_L of (1/T) Σ_t ||α - L s||²_Γ + λ||L||²_F at the current L (zero after observe)."""
        g = 2.0 * self.lam * self._L
        for m in self.tasks.values():
            g -= 2.0 / self.T * np.outer(m.hessian @ (m.alpha - self._L @ m.s), m.s)
        return g
