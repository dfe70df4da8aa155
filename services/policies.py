"""The policies that drive the robot, in one place: the agent acts with them, the learners fit their
parameters, and `from_params` turns the wire's `PolicyParams` into one.

Every policy has a `mode` (the episode mode it acts in), `act(observation, rng) -> Command` and
`deterministic()` (itself without exploration: the Gaussian's mean, greedy Q), which is what evaluation
runs. Randomness comes only from the generator passed to `act`.

| policy                 | mode       | acts                                                            |
|------------------------|------------|-----------------------------------------------------------------|
| GaussianLinearPolicy   | continuous | a ~ N(θ φ(s), diag σ²), φ below; the PG learners' policy         |
| ProportionalController | continuous | v_l = k_d · d (· cos ω), v_ω = k_ω ω: hand-tuned baselines       |
| GreedyQPolicy          | discrete   | argmax_a Q(s, a)                                                 |
| DemonstrationPolicy    | discrete   | π_u: the user's most frequent action in s (nearest seen state)   |
| PQMixPolicy            | discrete   | the paper's scheme: random w.p. p, π_u w.p. q, else greedy       |
| RandomPolicy           | either     | uniform actions: the floor of every comparison                   |

The Gaussian policies' feature map φ is named by the policy (`services/features.py`). The paper's tasks use
`dcos-omega`, φ(s) = (d·cos ω, ω) on s = (d m, ω deg): d·cos ω is the distance *along the heading*, large
when the target is ahead and far, zero when it is abeam, negative behind, so v_l = θ·φ slows down (or backs
off) while the robot still has to turn; a linear policy on d instead drives fast arcs and, on (10, 0.1),
skids into orbits around the target. It has no constant feature: with one, the mean policy v_l = k d cos ω
+ b stops where d cos ω = -b/k, and once that is past the 0.55 m success radius the deterministic policy
never arrives (docs/learning.md). The task family's `rich` map has one, and much more (docs/family.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal, NamedTuple, Protocol

import numpy as np

from schemas.messages import ACTION_LIMIT, ANGLE_BINS, Observation, PolicyParams
from services.features import DCOS_OMEGA, DEFAULT_FEATURES, N_ACTIONS, FeatureMap, feature_map

Mode = Literal["continuous", "discrete"]

# ----------------------------------------------------------------------------- continuous (PG)

#: Exploration std of a new Gaussian policy (m/s, rad/s).
SIGMA_DEFAULT = (0.15, 0.3)
#: The user policy π_u of the PG learners: v_l = 0.5 d cos ω, v_ω = 2 ω. Hand-found like the paper's θ_u.
THETA_USER = np.array([[0.5, 0.0], [0.0, 2.0]])
#: The weights a mirror-symmetric policy may use (docs/learning.md, "Mirror symmetry"). Reflecting the world
#: left-right maps ω -> -ω and v_ω -> -v_ω and keeps v_l, and the arena, robot and friction are symmetric,
#: so the best policy is symmetric too: v_l even in ω (from d cos ω only), v_ω odd (from ω only).
MIRROR_MASK = DCOS_OMEGA.mirror_mask


def phi(states: np.ndarray) -> np.ndarray:
    """φ of the paper's map for states (..., 2) of (d m, ω deg) -> (..., 2)."""
    return DCOS_OMEGA(states)


def user_theta(features: str = DEFAULT_FEATURES) -> np.ndarray:
    """θ_u on the map `features`: v_l = 0.5 d cos ω, v_ω = 2 ω, every other weight 0."""
    return feature_map(features).embed(THETA_USER)


class Command(NamedTuple):
    """One decision: (v_l m/s, v_ω rad/s) for a continuous episode, or a discrete action (0 F, 1 L, 2 R)."""

    linear: float = 0.0
    angular: float = 0.0
    discrete: int | None = None


class Policy(Protocol):
    mode: Mode

    def act(self, observation: Observation, rng: np.random.Generator) -> Command: ...
    def deterministic(self) -> Policy: ...


@dataclass
class GaussianLinearPolicy:
    """a ~ N(θ φ(s), diag σ²); θ (2, n) on the feature map named `features`, σ (2,). With `exploring=False`
    it acts with the mean."""

    theta: np.ndarray = field(default_factory=lambda: np.zeros((N_ACTIONS, DCOS_OMEGA.n)))
    sigma: np.ndarray = field(default_factory=lambda: np.array(SIGMA_DEFAULT))
    exploring: bool = True
    mode: Mode = "continuous"
    features: str = DEFAULT_FEATURES

    @property
    def feature_map(self) -> FeatureMap:
        return feature_map(self.features)

    def mean(self, inputs: np.ndarray) -> np.ndarray:
        """The mean action for the map's inputs (n_inputs,): (d, ω deg[, readings])."""
        return self.theta @ self.feature_map(inputs)

    def sample(self, inputs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return self.mean(inputs) + self.sigma * rng.standard_normal(N_ACTIONS)

    def act(self, observation: Observation, rng: np.random.Generator) -> Command:
        s = self.feature_map.observation_inputs(observation)
        a = self.sample(s, rng) if self.exploring else self.mean(s)
        return Command(float(a[0]), float(a[1]))

    def deterministic(self) -> GaussianLinearPolicy:
        return replace(self, exploring=False)


@dataclass
class ParameterExploringPolicy:
    """PGPE's exploration (Sehnke et al. 2010; docs/lifelong.md, "PGPE"): each episode runs the mean policy
    deterministically at θ + B z, z ~ N(0, σ_p² I_m) (B (d, m): `basis`, None for the identity on vec θ),
    or at θ − B `mirror` when the learner asks for the antithetic twin of an episode. `draw` gives the
    episode's policy and its z, which the trajectory carries; `deterministic` is the mean."""

    mean_policy: GaussianLinearPolicy
    sigma_p: float
    basis: np.ndarray | None = None
    mirror: np.ndarray | None = None
    mode: Mode = "continuous"

    @property
    def theta(self) -> np.ndarray:
        return self.mean_policy.theta

    @property
    def features(self) -> str:
        return self.mean_policy.features

    @property
    def dimension(self) -> int:
        """m, the length of z."""
        return self.theta.size if self.basis is None else self.basis.shape[1]

    def draw(self, rng: np.random.Generator) -> tuple[GaussianLinearPolicy, np.ndarray]:
        """(the episode's deterministic policy, z (m,))."""
        z = -self.mirror if self.mirror is not None else self.sigma_p * rng.standard_normal(self.dimension)
        step = z if self.basis is None else self.basis @ z
        theta = self.theta + step.reshape(self.theta.shape)
        return replace(self.mean_policy, theta=theta, exploring=False), z

    def act(self, observation: Observation, rng: np.random.Generator) -> Command:
        """The mean's action: an episode of exploration runs `draw`'s policy (`rollout`)."""
        return self.deterministic().act(observation, rng)

    def deterministic(self) -> GaussianLinearPolicy:
        return self.mean_policy.deterministic()


@dataclass
class CloningStats:
    """Running least-squares statistics ΦᵀΦ (n, n) and ΦᵀA (n, 2) of a user's (state, action) pairs on the
    map `features`, so that cloning θ costs the same however many user episodes came before."""

    features: str = DEFAULT_FEATURES
    gram: np.ndarray | None = None
    cross: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = feature_map(self.features).n
        self.gram = np.zeros((n, n)) if self.gram is None else self.gram
        self.cross = np.zeros((n, N_ACTIONS)) if self.cross is None else self.cross

    def add(self, inputs: np.ndarray, actions: np.ndarray) -> None:
        """inputs (N, n_inputs) of the map ((d, ω deg[, readings])), actions (N, 2) the user took there."""
        features = feature_map(self.features)(inputs)
        self.gram = self.gram + features.T @ features
        self.cross = self.cross + features.T @ actions

    def theta(self, ridge: float = 1e-6) -> np.ndarray:
        """θ (2, n) = argmin Σ ||a - θ φ(s)||² + ridge ||θ||²: behaviour cloning of the user."""
        return np.linalg.solve(self.gram + ridge * np.eye(len(self.gram)), self.cross).T


def clone_theta(inputs: np.ndarray, actions: np.ndarray, ridge: float = 1e-6, features: str = DEFAULT_FEATURES):
    """θ (2, n) by least squares of actions (N, 2) on φ(inputs): θ_u from demonstrations."""
    stats = CloningStats(features)
    stats.add(inputs, actions)
    return stats.theta(ridge)


@dataclass(frozen=True)
class ProportionalController:
    """v_l = k_d · d · cos ω (`along_heading`) or k_d · d, and v_ω = k_ω · ω (ω in radians)."""

    k_d: float = 0.8
    k_omega: float = 2.0
    along_heading: bool = False
    mode: Mode = "continuous"

    def act(self, observation: Observation, rng: np.random.Generator) -> Command:
        omega = math.radians(observation.omega_deg)
        reach = observation.d * (math.cos(omega) if self.along_heading else 1.0)
        return Command(self.k_d * reach, self.k_omega * omega)

    def deterministic(self) -> ProportionalController:
        return self


@dataclass(frozen=True)
class RandomPolicy:
    """The floor of every comparison: uniform actions, (v_l, v_ω) in ±`limit` or F/L/R. It has no
    deterministic version; `deterministic()` is itself, drawing from the generator it is given."""

    mode: Mode = "continuous"
    limit: float = ACTION_LIMIT

    def act(self, observation: Observation, rng: np.random.Generator) -> Command:
        if self.mode == "discrete":
            return Command(discrete=int(rng.integers(Q_ACTIONS)))
        v, w = rng.uniform(-self.limit, self.limit, size=2)
        return Command(float(v), float(w))

    def deterministic(self) -> RandomPolicy:
        return self


# -------------------------------------------------------------------------------- discrete (Q)

Q_ACTIONS = 3  # 0 Forward, 1 Left, 2 Right
StateKind = Literal["2d", "3d"]


def state_columns(kind: str) -> tuple[int, ...]:
    """Which columns of ([d], [ω]/12, [β]/12, [ζ]/12) form the Q state."""
    if kind == "2d":
        return (0, 1)
    if kind == "3d":
        return (0, 2, 3)
    raise ValueError(f"state kind must be '2d' or '3d', got {kind!r}")


def state_shape(kind: str, distance_bins: int) -> tuple[int, ...]:
    return (distance_bins, ANGLE_BINS) if kind == "2d" else (distance_bins, ANGLE_BINS, ANGLE_BINS)


def q_state(bins: tuple[int, ...] | np.ndarray, kind: str, distance_bins: int) -> tuple[int, ...]:
    """The Q state (its columns of the full bins, [d] capped at the last bin)."""
    shape = state_shape(kind, distance_bins)
    return tuple(int(min(int(np.asarray(bins)[c]), n - 1)) for c, n in zip(state_columns(kind), shape, strict=True))


def q_row(bins: tuple[int, ...] | np.ndarray, kind: str, distance_bins: int) -> int:
    """Flat table row of a full ([d], [ω], [β], [ζ]) bin tuple."""
    return int(np.ravel_multi_index(q_state(bins, kind, distance_bins), state_shape(kind, distance_bins)))


def q_rows(discrete_states: np.ndarray, kind: str, distance_bins: int) -> np.ndarray:
    """`q_row` of every row of full bins (N, 4) -> (N,), vectorized."""
    shape = state_shape(kind, distance_bins)
    cols = np.asarray(discrete_states, dtype=np.int64)[:, list(state_columns(kind))]
    cols = np.minimum(cols, np.array(shape) - 1)
    return np.ravel_multi_index(tuple(cols.T), shape)


def _bins(o: Observation) -> tuple[int, int, int, int]:
    return o.d_bin, o.omega_bin, o.beta_bin, o.zeta_bin


def greedy(values: np.ndarray, rng: np.random.Generator | None) -> int:
    """argmax; ties broken at random with `rng` (a zero table must not always pick Forward), or by the
    first index when `rng` is None (the deterministic policy)."""
    best = np.flatnonzero(values == values.max())
    return int(best[0] if len(best) == 1 or rng is None else rng.choice(best))


@dataclass
class GreedyQPolicy:
    """argmax_a Q(s, a) over a table (n_states, 3) indexed by `q_row`."""

    table: np.ndarray
    kind: StateKind = "2d"
    distance_bins: int = 8
    random_ties: bool = True
    mode: Mode = "discrete"

    @classmethod
    def empty(cls, kind: StateKind = "2d", distance_bins: int = 8) -> GreedyQPolicy:
        """All-zero table: every action ties, so the random tie-break makes it a random walk."""
        return cls(np.zeros((int(np.prod(state_shape(kind, distance_bins))), Q_ACTIONS)), kind, distance_bins)

    def __post_init__(self) -> None:
        want = (int(np.prod(state_shape(self.kind, self.distance_bins))), Q_ACTIONS)
        if np.shape(self.table) != want:
            raise ValueError(f"Q table has shape {np.shape(self.table)}, expected {want} for a {self.kind} state")

    def choose(self, bins: tuple[int, ...], rng: np.random.Generator) -> int:
        row = self.table[q_row(bins, self.kind, self.distance_bins)]
        return greedy(row, rng if self.random_ties else None)

    def act(self, observation: Observation, rng: np.random.Generator) -> Command:
        return Command(discrete=self.choose(_bins(observation), rng))

    def deterministic(self) -> GreedyQPolicy:
        return replace(self, random_ties=False)


def bin_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """|Δ[d]| + Σ circular |Δ angle bin| between state a (k,) and states b (m, k)."""
    diff = np.abs(b - a)
    angle = np.minimum(diff[:, 1:], ANGLE_BINS - diff[:, 1:])
    return diff[:, 0] + angle.sum(axis=1)


class DemonstrationPolicy:
    """π_u(s, a) = n(s, a) / Σ_a n(s, a), the frequency of a in s over the user's demonstrations; acts by
    argmax. A state never demonstrated uses the nearest demonstrated one (`bin_distance`)."""

    mode: Mode = "discrete"

    def __init__(self, kind: StateKind = "2d", distance_bins: int = 8, counts: np.ndarray | None = None):
        self.kind, self.distance_bins = kind, distance_bins
        shape = (*state_shape(kind, distance_bins), Q_ACTIONS)
        if counts is not None and np.shape(counts) != shape:
            raise ValueError(f"demonstration counts have shape {np.shape(counts)}, expected {shape}")
        self.counts = np.zeros(shape, dtype=np.int64) if counts is None else np.array(counts, dtype=np.int64)

    def add(self, discrete_states: np.ndarray, action_indices: np.ndarray) -> None:
        """Count demonstrated pairs. discrete_states: (N, 4) full bins; action_indices: (N,), -1 ignored."""
        for bins, a in zip(np.asarray(discrete_states), np.asarray(action_indices), strict=True):
            if 0 <= a < Q_ACTIONS:
                self.counts[q_state(bins, self.kind, self.distance_bins)][a] += 1

    @property
    def empty(self) -> bool:
        return not self.counts.any()

    def probabilities(self, state: tuple[int, ...]) -> np.ndarray:
        """π_u(s, ·) at the Q state itself, or at the nearest demonstrated state."""
        n = self.counts[tuple(state)]
        if n.sum() == 0:
            n = self.counts[tuple(self.nearest(state))]
        return n / n.sum()

    def nearest(self, state: tuple[int, ...]) -> tuple[int, ...]:
        if self.empty:
            raise ValueError("no demonstrations loaded: the user policy is undefined (--demos)")
        seen = np.argwhere(self.counts.sum(axis=-1) > 0)
        return tuple(int(v) for v in seen[int(np.argmin(bin_distance(np.asarray(state), seen)))])

    def choose(self, bins: tuple[int, ...]) -> int:
        return int(np.argmax(self.probabilities(q_state(bins, self.kind, self.distance_bins))))

    def act(self, observation: Observation, rng: np.random.Generator) -> Command:
        return Command(discrete=self.choose(_bins(observation)))

    def deterministic(self) -> DemonstrationPolicy:
        return self


@dataclass
class PQMixPolicy:
    """The paper's exploration (§2.1): a random action with probability p, the user policy's with
    probability q (when there are demonstrations), else greedy."""

    greedy: GreedyQPolicy
    user: DemonstrationPolicy | None
    p: float
    q: float
    mode: Mode = "discrete"

    def act(self, observation: Observation, rng: np.random.Generator) -> Command:
        u = rng.random()
        if u < self.p:
            return Command(discrete=int(rng.integers(Q_ACTIONS)))
        if u < self.p + self.q and self.user is not None and not self.user.empty:
            return self.user.act(observation, rng)
        return self.greedy.act(observation, rng)

    def deterministic(self) -> GreedyQPolicy:
        return self.greedy.deterministic()


# ------------------------------------------------------------------------------------ the wire


def from_params(params: PolicyParams, user: DemonstrationPolicy | None = None) -> Policy:
    """The policy a `PolicyParams` describes: Gaussian for the PG learners; for Q-learning the p/q mix
    (with `user` as π_u) when p or q is positive, else greedy. ValueError for parameters that do not fit."""
    if (params.algorithm == "q-learning") != (params.q_table is not None):
        want = "a q_table" if params.algorithm == "q-learning" else "theta and no q_table"
        raise ValueError(f"a {params.algorithm} policy must carry {want}")
    if params.q_table is not None:
        kind = params.state_kind or "2d"
        rows, cols = params.q_table.shape
        per_bin = int(np.prod(state_shape(kind, 1)))
        if cols != Q_ACTIONS or rows == 0 or rows % per_bin:
            raise ValueError(
                f"q_table of shape {params.q_table.shape} does not fit a {kind} state: "
                f"need (k * {per_bin}, {Q_ACTIONS})"
            )
        table = GreedyQPolicy(params.q_table, kind, rows // per_bin)
        return PQMixPolicy(table, user, params.p_random, params.q_user) if params.p_random or params.q_user else table
    if params.theta is None:
        raise ValueError(f"{params.algorithm} policy for task {params.task_index} has neither theta nor q_table")
    theta, fmap = np.asarray(params.theta), feature_map(params.features)  # (an unknown map is a ValueError)
    if theta.shape != (N_ACTIONS, fmap.n):
        raise ValueError(f"theta of shape {theta.shape} does not fit φ = {fmap.name} ({N_ACTIONS}, {fmap.n})")
    sigma = np.array(SIGMA_DEFAULT) if params.sigma is None else np.asarray(params.sigma)
    if sigma.shape != (N_ACTIONS,) or np.any(sigma < 0):  # (the schema refuses NaN and infinity)
        raise ValueError(f"sigma must be {N_ACTIONS} non-negative stds, got {sigma.tolist()}")
    gaussian = GaussianLinearPolicy(theta.copy(), sigma.copy(), features=fmap.name)
    if params.parameter_sigma == 0.0:
        return gaussian
    basis = None if params.noise_basis is None else np.array(params.noise_basis)
    mirror = None if params.noise_mirror is None else np.array(params.noise_mirror)
    return ParameterExploringPolicy(gaussian, params.parameter_sigma, basis, mirror)  # (the schema checks shapes)


def gaussian_params(
    algorithm: str,
    task: int,
    version: int,
    policy: GaussianLinearPolicy | ParameterExploringPolicy,
) -> PolicyParams:
    """The wire form of a Gaussian policy, or of a parameter-exploring one (its mean, σ_p, B, mirror)."""
    explore = policy if isinstance(policy, ParameterExploringPolicy) else None
    gaussian = policy.mean_policy if explore else policy
    return PolicyParams(
        algorithm=algorithm,  # type: ignore[arg-type]
        task_index=task,
        version=version,
        features=gaussian.features,
        theta=gaussian.theta,
        sigma=gaussian.sigma,
        parameter_sigma=explore.sigma_p if explore else 0.0,
        noise_basis=explore.basis if explore else None,
        noise_mirror=explore.mirror if explore else None,
    )


def with_latent(params: PolicyParams, basis: np.ndarray, code: np.ndarray | None) -> PolicyParams:
    """`params` carrying the latent basis L (2 n_features, k) and the task's code s (k,), for viewers; an
    L still without columns is left out."""
    if basis.ndim != 2 or basis.shape[1] == 0 or (params.theta is not None and basis.shape[0] != params.theta.size):
        return params
    code = None if code is None or np.shape(code) != (basis.shape[1],) else np.asarray(code)
    return params.model_copy(update={"latent_basis": np.array(basis), "latent_code": code})
