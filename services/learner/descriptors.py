"""Zero-shot codes from task descriptors (TaDeLL: Isele, Rostami & Eaton, IJCAI 2016), over a learner's basis.

Each task t met so far has a descriptor m_t (`schemas.messages.DESCRIPTOR_FIELDS`, the factors world_control
sets) and a code s_t in the basis L. A dictionary D couples the two, and a task never met gets its code from
its descriptor alone, before any trajectory of it (docs/lifelong.md, "Zero-shot"):

| symbol | shape  | meaning                                                                 |
|--------|--------|-------------------------------------------------------------------------|
| m_t    | (p,)   | task t's descriptor                                                     |
| φ(m)   | (p',)  | m standardized over the tasks met (factors that never vary dropped)     |
| s_t    | (k,)   | task t's code; s̄ their mean                                             |
| W      | (k, p')| the code regression: s_t − s̄ ≈ W φ(m_t)                                 |
| D      | (p', k)| TaDeLL's descriptor dictionary: φ(m_t) ≈ D (s_t − s̄)                    |

    φ(m) = (m − m̄) / sd(m)                                                            (eq. Z1)

sarl's default map (``regression``) predicts the code from the descriptor:

    W = argmin Σ_t ‖(s_t − s̄) − W φ(m_t)‖² + λ ‖W‖²,  in closed form                  (eq. Z2r)
    s̃ = s̄ + W φ(m)                                                                   (eq. Z3r)

TaDeLL's own map (``dictionary``) models the descriptor from the code and inverts that model:

    D = argmin Σ_t ‖φ(m_t) − D (s_t − s̄)‖² + λ ‖D‖²,  in closed form                 (eq. Z2)
    s̃ = s̄ + argmin_u ‖φ(m) − D u‖² + μ ‖u‖₁    (a Lasso)                             (eq. Z3)

and either way θ̃ = L s̃                                                               (eq. Z4)

Why the regression is the default (docs/lifelong.md, "Zero-shot"): the dictionary's inversion weighs every
standardized factor alike, so the factors that do not shape the policy (friction, noise, payload on the
rescue family) pull the code as hard as those that do (the bearing offset, the worn wheel). Measured by
`sarl experiment zero-shot` (a basis of the other 39 tasks' θ*, leave one out, 20 starts a task): the
dictionary's zero-shot start succeeded on 30% of the family (k = 2), the regression's on 87% (k = 2 and 3).

TaDeLL fits L, D and the codes jointly; here the codes are the learner's own (trained in the basis by
LPG-FTW, encoded by PG-ELLA), and W or D is refitted from every task's pair each time (a few dozen tasks: no
running sums needed). The centring makes the average descriptor give the mean code s̄, the start a learner
takes without descriptors.
"""

from __future__ import annotations

import numpy as np

from schemas.messages import DESCRIPTOR_FIELDS
from services.learner.pg_ella_basis import lasso

DESCRIPTOR_LENGTH = len(DESCRIPTOR_FIELDS)
ZERO_SHOT_MAPS = ("regression", "dictionary")


def checked_descriptor(descriptor, length: int) -> np.ndarray:
    """A descriptor as a float array (length,); ValueError, one line, for a wrong length or a non-finite value."""
    m = np.asarray(descriptor, dtype=np.float64).reshape(-1)
    if m.shape != (length,):
        raise ValueError(f"a task descriptor has {length} values (DESCRIPTOR_FIELDS), got {m.size}")
    if not np.all(np.isfinite(m)):
        raise ValueError(f"a task descriptor must be finite, got {m.tolist()}")
    return m


def check_map(how: str, field: str = "zero-shot map") -> None:
    """ValueError naming `field` unless `how` is one of ZERO_SHOT_MAPS."""
    if how not in ZERO_SHOT_MAPS:
        raise ValueError(f"{field} must be one of {', '.join(ZERO_SHOT_MAPS)}, got {how!r}")


def code_for(
    descriptor: np.ndarray,
    descriptors: dict[int, np.ndarray],
    codes: dict[int, np.ndarray],
    ridge: float,
    mu: float,
    how: str = "regression",
    weights: dict[int, float] | None = None,
) -> np.ndarray | None:
    """s̃ (k,) for `descriptor` from the tasks that have both a descriptor and a code (module docstring; `how`
    one of ZERO_SHOT_MAPS; `weights` per task, 1 where missing); None with fewer than two such tasks (the
    caller keeps its own start)."""
    known = [t for t in codes if t in descriptors]
    if len(known) < 2:
        return None
    M = np.array([descriptors[t] for t in known])
    S = np.array([codes[t] for t in known])
    w = None if weights is None else np.array([weights.get(t, 1.0) for t in known])
    return zero_shot_code(M, S, descriptor, ridge, mu, how, w)


def _normalized(weights: np.ndarray | None, n: int) -> np.ndarray | None:
    """Weights (n,) summing to 1 (all zero: equal), None for none; ValueError unless finite and >= 0."""
    if weights is None:
        return None
    w = np.asarray(weights, np.float64)
    if w.shape != (n,) or not np.isfinite(w).all() or np.any(w < 0):
        raise ValueError(f"need one finite weight >= 0 per task ({n}), got {w.tolist()}")
    return w / w.sum() if w.sum() > 0 else np.full(n, 1.0 / n)


def zero_shot_code(
    descriptors: np.ndarray,
    codes: np.ndarray,
    descriptor: np.ndarray,
    ridge: float = 1.0,
    mu: float = 1e-3,
    how: str = "regression",
    weights: np.ndarray | None = None,
) -> np.ndarray:
    """s̃ (k,) for a new task's descriptor (p,) from the met tasks' descriptors (T, p) and codes (T, k): the
    code regression (eqs. Z1, Z2r, Z3r) or TaDeLL's dictionary (eqs. Z1-Z3). `weights` (T,) ≥ 0 weigh the
    tasks in the means and in the regression (eq. Z2w; none: all alike). With fewer than two tasks, or no
    factor that varies, there is nothing to regress on: the (weighted) mean code."""
    check_map(how)
    M, S = np.asarray(descriptors, np.float64), np.asarray(codes, np.float64)
    w = _normalized(weights, len(M))
    s_bar = S.mean(axis=0) if w is None else w @ S
    if len(M) < 2:
        return s_bar
    m_bar, sd = (M.mean(axis=0), M.std(axis=0)) if w is None else (w @ M, np.sqrt(w @ (M - w @ M) ** 2))
    varies = sd > 1e-12 * (1.0 + np.abs(m_bar))
    if not varies.any():
        return s_bar
    Phi = (M[:, varies] - m_bar[varies]) / sd[varies]  # eq. Z1
    phi = (np.asarray(descriptor, np.float64)[varies] - m_bar[varies]) / sd[varies]
    U = S - s_bar
    if how == "regression":
        # eq. Z2r, weighted (Z2w): Σ_t w_t ‖(s_t − s̄) − W φ(m_t)‖² + λ ‖W‖² / T, which is Z2r at equal weights
        if w is not None:
            Phi, U = Phi * np.sqrt(w * len(M))[:, None], U * np.sqrt(w * len(M))[:, None]
        W = np.linalg.solve(Phi.T @ Phi + ridge * np.eye(Phi.shape[1]), Phi.T @ U).T  # (k, p')
        return s_bar + W @ phi  # eq. Z3r
    D = np.linalg.solve(U.T @ U + ridge * np.eye(U.shape[1]), U.T @ Phi).T  # eq. Z2: (p', k)
    return s_bar + lasso(D.T @ D, D.T @ phi, mu)  # eq. Z3
