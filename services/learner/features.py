"""The PG feature map φ(s) and the hand-written user policy θ_u in the same θ space.

State s = (d m, ω deg). The Gaussian policies act on

    φ(s) = (d·cos ω, ω, 1)        (ω in radians)

- d·cos ω is the distance *along the heading*: it is large when the target is ahead and far, zero when
  the target is abeam and negative behind, so v_l = θ·φ slows down (or backs off) while the robot still has
  to turn. Without it a linear policy on (d, ω, 1) drives fast arcs and, on (10, 0.1), skids into orbits
  around the target (`sarl bench learn`: 5% success for v = 0.8 d against 100% for v = 0.3 d cos ω).
- ω (rad) drives the turn: v_ω = 2 ω is a proportional heading controller.
- 1 is the bias (constant creep or turn).
All three are O(1) over the arena (|d cos ω| <= 14 m, |ω| <= π), so no further scaling is needed.

θ has shape (2, 3): row 0 gives v_l, row 1 gives v_ω.
"""

from __future__ import annotations

import numpy as np

FEATURES_NAME = "dcos-omega-bias"
N_FEATURES = 3
N_ACTIONS = 2

#: The user policy π_u: v_l = 0.5 d cos ω, v_ω = 2 ω. Hand-found like the paper's θ_u; reaches the target
#: on the grippy and slippery tasks, but is too fast for (10, 0.1), where it often skids past.
THETA_USER = np.array([[0.5, 0.0, 0.0], [0.0, 2.0, 0.0]])


def phi(states: np.ndarray) -> np.ndarray:
    """φ for states (..., 2) of (d m, ω deg) -> (..., 3)."""
    s = np.asarray(states, dtype=np.float64)
    d, omega = s[..., 0], np.radians(s[..., 1])
    return np.stack((d * np.cos(omega), omega, np.ones_like(d)), axis=-1)
