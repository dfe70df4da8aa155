"""Run one episode on an environment core in-process and record it as arrays (a Trajectory's body).

The agent service runs the same loop over zenoh; tests and benchmarks run it here, without a network.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from services.environment.core import RescueEnvCore, StepOutcome


@dataclass(frozen=True)
class EpisodeRecord:
    """One episode. H = actions taken. States are (d m, ω deg); discrete states ([d], [ω], [β], [ζ])."""

    task: int
    states: np.ndarray  # (H+1, 2)
    discrete_states: np.ndarray  # (H+1, 4)
    actions: np.ndarray  # (H, 2) as sampled by the policy, before clipping
    action_indices: np.ndarray  # (H,) discrete action or -1
    rewards: np.ndarray  # (H,)
    terminated: bool
    truncated: bool
    distance_driven: float
    final_d: float
    final_omega_deg: float
    truncation_reason: str

    @property
    def steps(self) -> int:
        return len(self.rewards)

    @property
    def success(self) -> bool:
        return self.terminated

    @property
    def total_reward(self) -> float:
        return float(self.rewards.sum())


class EpisodeRecorder:
    """Accumulates outcomes of one episode into arrays."""

    def __init__(self, first: StepOutcome):
        self.states = [first.state]
        self.discrete = [first.bins]
        self.actions: list[tuple[float, float]] = []
        self.indices: list[int] = []
        self.rewards: list[float] = []
        self.last = first

    def add(self, action: tuple[float, float], index: int, outcome: StepOutcome) -> None:
        self.actions.append(action)
        self.indices.append(index)
        self.rewards.append(outcome.reward)
        self.states.append(outcome.state)
        self.discrete.append(outcome.bins)
        self.last = outcome

    def record(self, task: int) -> EpisodeRecord:
        o = self.last
        return EpisodeRecord(
            task=task,
            states=np.array(self.states),
            discrete_states=np.array(self.discrete, np.int64),
            actions=np.array(self.actions, dtype=np.float64).reshape(-1, 2),
            action_indices=np.array(self.indices, dtype=np.int64),
            rewards=np.array(self.rewards),
            terminated=o.terminated,
            truncated=o.truncated,
            distance_driven=o.distance_driven,
            final_d=o.geometry.d,
            final_omega_deg=o.geometry.omega_deg,
            truncation_reason=o.truncation_reason,
        )


def run_continuous(
    core: RescueEnvCore,
    act: Callable[[np.ndarray], np.ndarray],
    rng: np.random.Generator,
    task: int,
    max_steps: int | None = None,
) -> EpisodeRecord:
    """One continuous episode: `act(state (2,)) -> (v_l, v_ω)`; the start is drawn from `rng`."""
    rec = EpisodeRecorder(core.reset(rng, "continuous", max_steps=max_steps))
    while not (rec.last.terminated or rec.last.truncated):
        a = np.asarray(act(rec.last.state), dtype=np.float64)
        rec.add((float(a[0]), float(a[1])), -1, core.step(a[0], a[1]))
    return rec.record(task)


def run_discrete(
    core: RescueEnvCore,
    act: Callable[[tuple[int, int, int, int]], int],
    rng: np.random.Generator,
    task: int,
    max_steps: int | None = None,
) -> EpisodeRecord:
    """One discrete episode: `act(bins) -> 0 F | 1 L | 2 R`."""
    rec = EpisodeRecorder(core.reset(rng, "discrete", max_steps=max_steps))
    while not (rec.last.terminated or rec.last.truncated):
        index = int(act(rec.last.bins))
        command = core.config.discrete_actions[index]
        rec.add((command.linear, command.angular), index, core.step_discrete(index))
    return rec.record(task)
