"""Tabular Q-learning with the paper's exploration scheme (§2.1) and the demonstrated user policy (§5.1.1).

| symbol | meaning                                                                  |
|--------|--------------------------------------------------------------------------|
| s      | discrete state: ([d], [ω]/12) ("2d") or ([d], [β]/12, [ζ]/12) ("3d")       |
| a      | 0 Forward, 1 Left, 2 Right                                               |
| Q      | table (n_states, 3), zeros at start                                      |
| α, γ   | learning rate 0.1, discount 0.9                                          |
| p, q   | probability of a random action, of the user policy's action             |

Acting: with probability p a uniformly random action, with probability q the user policy π_u's action,
else argmax_a Q(s, a) (ties broken at random). Every `decay_every` episodes p and q are multiplied by
`decay` (paper: "decrease by 1% every 1,000 episodes", i.e. decay 0.99).

Update, per transition (s, a, r, s'):

    δ = r + γ max_a' Q(s', a') [0 if s' terminal] - Q(s, a)      (eq. Q1)
    Q(s, a) += α δ                                              (eq. Q2)

User policy: π_u(s, a) = n(s, a) / Σ_a n(s, a), the frequency of a in s over the user's demonstrations;
it acts by argmax. A state never demonstrated uses the nearest demonstrated one (|Δ[d]| plus circular
distance of the angle bins).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from schemas.messages import ANGLE_BINS

N_ACTIONS = 3


def state_columns(kind: str) -> tuple[int, ...]:
    """Which columns of ([d], [ω], [β], [ζ]) form the Q state."""
    if kind == "2d":
        return (0, 1)
    if kind == "3d":
        return (0, 2, 3)
    raise ValueError(f"state kind must be '2d' or '3d', got {kind!r}")


def state_shape(kind: str, distance_bins: int) -> tuple[int, ...]:
    return (distance_bins, ANGLE_BINS) if kind == "2d" else (distance_bins, ANGLE_BINS, ANGLE_BINS)


def bin_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """|Δ[d]| + Σ circular |Δ angle bin| between state a (k,) and states b (m, k)."""
    diff = np.abs(b - a)
    angle = np.minimum(diff[:, 1:], ANGLE_BINS - diff[:, 1:])
    return diff[:, 0] + angle.sum(axis=1)


class DemonstrationPolicy:
    """π_u from demonstrated (state, action) pairs, with nearest-state fallback."""

    def __init__(self, kind: str = "2d", distance_bins: int = 8):
        self.kind, self.distance_bins = kind, distance_bins
        self.counts = np.zeros((*state_shape(kind, distance_bins), N_ACTIONS), dtype=np.int64)

    def add(self, discrete_states: np.ndarray, action_indices: np.ndarray) -> None:
        """Count demonstrated pairs. discrete_states: (N, 4) full bins; action_indices: (N,), -1 ignored."""
        cols = state_columns(self.kind)
        for s, a in zip(np.asarray(discrete_states)[:, cols], np.asarray(action_indices), strict=True):
            if 0 <= a < N_ACTIONS:
                self.counts[tuple(np.minimum(s, np.array(self.counts.shape[:-1]) - 1))][a] += 1

    @property
    def empty(self) -> bool:
        return not self.counts.any()

    def probabilities(self, state: tuple[int, ...]) -> np.ndarray:
        """π_u(s, ·) at the state itself, or at the nearest demonstrated state."""
        n = self.counts[tuple(state)]
        if n.sum() == 0:
            n = self.counts[tuple(self.nearest(state))]
        return n / n.sum()

    def nearest(self, state: tuple[int, ...]) -> tuple[int, ...]:
        if self.empty:
            raise ValueError("no demonstrations loaded: the user policy is undefined")
        seen = np.argwhere(self.counts.sum(axis=-1) > 0)
        return tuple(int(v) for v in seen[int(np.argmin(bin_distance(np.asarray(state), seen)))])

    def act(self, state: tuple[int, ...]) -> int:
        return int(np.argmax(self.probabilities(state)))


@dataclass(frozen=True)
class QConfig:
    kind: str = "2d"
    distance_bins: int = 8
    alpha: float = 0.1
    gamma: float = 0.9
    p_random: float = 0.2
    q_user: float = 0.65
    decay: float = 0.99
    decay_every: int = 1000

    def __post_init__(self) -> None:
        state_columns(self.kind)
        for name in ("alpha", "gamma", "p_random", "q_user", "decay"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if self.p_random + self.q_user > 1.0:
            raise ValueError("p_random + q_user must not exceed 1")
        if self.decay_every < 1:
            raise ValueError("decay_every must be >= 1")


class QLearning:
    """One Q table per task (the tasks differ in dynamics), with the p/q/greedy scheme."""

    name = "q-learning"

    def __init__(self, config: QConfig | None = None, user: DemonstrationPolicy | None = None):
        self.config = config or QConfig()
        self.user = user
        self.tables: dict[int, np.ndarray] = {}
        self.episodes = 0
        self.p, self.q = self.config.p_random, self.config.q_user

    def table(self, task: int) -> np.ndarray:
        if task not in self.tables:
            shape = state_shape(self.config.kind, self.config.distance_bins)
            self.tables[task] = np.zeros((int(np.prod(shape)), N_ACTIONS))
        return self.tables[task]

    def index(self, bins: tuple[int, ...] | np.ndarray) -> int:
        """Flat table row of a full ([d], [ω], [β], [ζ]) bin tuple."""
        cols = state_columns(self.config.kind)
        shape = state_shape(self.config.kind, self.config.distance_bins)
        s = np.minimum(np.asarray(bins)[list(cols)], np.array(shape) - 1)
        return int(np.ravel_multi_index(tuple(s), shape))

    def act(self, task: int, bins: tuple[int, ...], rng: np.random.Generator) -> int:
        """The paper's scheme: random with p, user with q (if demonstrations exist), else greedy."""
        u = rng.random()
        if u < self.p:
            return int(rng.integers(N_ACTIONS))
        if u < self.p + self.q and self.user is not None and not self.user.empty:
            cols = state_columns(self.config.kind)
            return self.user.act(tuple(int(b) for b in np.asarray(bins)[list(cols)]))
        return greedy(self.table(task)[self.index(bins)], rng)

    def observe(
        self, task: int, discrete_states: np.ndarray, action_indices: np.ndarray, rewards: np.ndarray, terminated: bool
    ) -> bool:
        """Q-update every transition of one episode (eqs. Q1-Q2) and advance the p/q decay."""
        Q, c = self.table(task), self.config
        rows = [self.index(b) for b in discrete_states]
        for h, (a, r) in enumerate(zip(action_indices, rewards, strict=True)):
            last = h == len(rewards) - 1
            bootstrap = 0.0 if (last and terminated) else c.gamma * Q[rows[h + 1]].max()
            td_error = r + bootstrap - Q[rows[h], a]  # eq. Q1
            Q[rows[h], a] += c.alpha * td_error  # eq. Q2
        self.episodes += 1
        if self.episodes % c.decay_every == 0:
            self.p, self.q = self.p * c.decay, self.q * c.decay
        return True


def greedy(values: np.ndarray, rng: np.random.Generator) -> int:
    """argmax with random tie-breaking (a zero table must not always pick Forward)."""
    best = np.flatnonzero(values == values.max())
    return int(best[0] if len(best) == 1 else rng.choice(best))
