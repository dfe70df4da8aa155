"""The feature maps φ of the linear Gaussian policies, by name (`PolicyParams.features`, `PGConfig.features`).

A map takes a policy's *inputs*, the readings an Observation carries, as an array (..., n_inputs), and
returns φ (..., n). ω is in degrees in the inputs and in radians below.

- `dcos-omega` (n = 2), inputs (d, ω): φ = (d·cos ω, ω);
- `rich` (n = 10), inputs (d, ω, odom v, odom ω, previous v_l, previous v_ω, visible):
  φ = (1, d·cos ω, ω, sin ω, d, odom v, odom ω, previous v_l, previous v_ω, visible).

`dcos-omega` is the paper's tasks' map and the default (docs/learning.md, "Why the policy has no constant
feature"). `rich` is for the task family (docs/family.md): a bias per action (a worn wheel or an offset
bearing needs one, of the sign of the fault), sin ω, d, the measured velocities and the previous command
(latency), and whether the target is in sight. Its 2 × 10 weights have no mirror mask: the family's
faults break the world's left-right symmetry.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from schemas.messages import READING_FIELDS, Observation, Trajectory

N_ACTIONS = 2  # (v_l m/s, v_ω rad/s)


@dataclass(frozen=True)
class FeatureMap:
    name: str
    labels: tuple[str, ...]  # φ's components, in order
    n_inputs: int  # 2: (d, ω); 7: with the Observation's READING_FIELDS

    @property
    def n(self) -> int:
        return len(self.labels)

    def __call__(self, inputs: np.ndarray) -> np.ndarray:
        """φ for inputs (..., n_inputs) -> (..., n)."""
        x = np.asarray(inputs, dtype=np.float64)
        d, omega = x[..., 0], np.radians(x[..., 1])
        if self.name == "dcos-omega":
            return np.stack((d * np.cos(omega), omega), axis=-1)
        ones = np.ones_like(d)
        return np.stack((ones, d * np.cos(omega), omega, np.sin(omega), d, *np.moveaxis(x[..., 2:], -1, 0)), axis=-1)

    def observation_inputs(self, o: Observation) -> np.ndarray:
        """The inputs (n_inputs,) an observation gives."""
        if self.n_inputs == 2:
            return np.array((o.d, o.omega_deg))
        return np.array((o.d, o.omega_deg, *(float(getattr(o, f)) for f in READING_FIELDS)))

    def trajectory_inputs(self, t: Trajectory) -> np.ndarray:
        """The inputs (H+1, n_inputs) of a trajectory's states; ValueError if it lacks the readings."""
        if self.n_inputs == 2:
            return t.states
        if t.readings is None:
            raise ValueError(f"the {self.name} features need Trajectory.readings, which this trajectory has not")
        return np.concatenate((t.states, t.readings), axis=1)

    def embed(self, theta_2: np.ndarray) -> np.ndarray:
        """A (2, 2) θ on (d·cos ω, ω) as this map's (2, n) θ: the same policy, every other weight 0."""
        theta = np.zeros((N_ACTIONS, self.n))
        theta[:, self.labels.index("d cos ω")] = theta_2[:, 0]
        theta[:, self.labels.index("ω")] = theta_2[:, 1]
        return theta

    @property
    def controller_mask(self) -> np.ndarray:
        """(2, n) bool: the weights of the paper's controller (v_l on d·cos ω, v_ω on ω, θ_u's) and each
        action's constant where the map has one: the weights a correction of a constant fault moves first
        (CMA-ES's first covariance, `cma_es.py`)."""
        mask = self.embed(np.eye(N_ACTIONS)) != 0
        if "1" in self.labels:
            mask[:, self.labels.index("1")] = True
        return mask

    @property
    def mirror_mask(self) -> np.ndarray | None:
        """The weights a mirror-symmetric policy may use (docs/learning.md, "Mirror symmetry"), if the map
        has a symmetric form: v_l even in ω (from d cos ω), v_ω odd (from ω)."""
        return np.eye(2) if self.name == "dcos-omega" else None


DCOS_OMEGA = FeatureMap("dcos-omega", ("d cos ω", "ω"), 2)
RICH = FeatureMap(
    "rich",
    ("1", "d cos ω", "ω", "sin ω", "d", "odom v", "odom ω", "previous v_l", "previous v_ω", "visible"),
    2 + len(READING_FIELDS),
)
FEATURE_MAPS: dict[str, FeatureMap] = {m.name: m for m in (DCOS_OMEGA, RICH)}
DEFAULT_FEATURES = DCOS_OMEGA.name


def feature_map(name: str) -> FeatureMap:
    """The map of that name ("" reads as the default, as an old sender means it); ValueError naming the
    known ones."""
    found = FEATURE_MAPS.get(name or DEFAULT_FEATURES)
    if found is None:
        raise ValueError(f"unknown features {name!r}; one of {', '.join(FEATURE_MAPS)}")
    return found
