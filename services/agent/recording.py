"""Assemble a Trajectory and its EpisodeMetrics from the StepResults of one episode (no network)."""

from __future__ import annotations

import numpy as np

from schemas.messages import EpisodeMetrics, StepResult, Trajectory


def _state(r: StepResult) -> tuple[float, float]:
    return r.observation.d, r.observation.omega_deg


def _bins(r: StepResult) -> tuple[int, int, int, int]:
    o = r.observation
    return o.d_bin, o.omega_bin, o.beta_bin, o.zeta_bin


class TrajectoryBuilder:
    def __init__(self, first: StepResult):
        self.states, self.bins = [_state(first)], [_bins(first)]
        self.actions: list[tuple[float, float]] = []
        self.indices: list[int] = []
        self.rewards: list[float] = []
        self.last = first

    @property
    def done(self) -> bool:
        return self.last.terminated or self.last.truncated

    def add(self, action: tuple[float, float], index: int | None, result: StepResult) -> None:
        self.actions.append(action)
        self.indices.append(-1 if index is None else index)
        self.rewards.append(result.reward)
        self.states.append(_state(result))
        self.bins.append(_bins(result))
        self.last = result

    def trajectory(
        self,
        robot: str,
        episode: int,
        seq: int,
        task: int,
        mode: str,
        source: str,
        algorithm: str | None,
        version: int,
        run: str = "",
    ) -> Trajectory:
        return Trajectory(
            robot=robot,
            episode=episode,
            seq=seq,
            run=run,
            task_index=task,
            mode=mode,  # type: ignore[arg-type]
            policy_source=source,
            policy_algorithm=algorithm,
            policy_version=version,  # type: ignore[arg-type]
            states=np.array(self.states),
            discrete_states=np.array(self.bins, dtype=np.int64),
            actions=np.array(self.actions, dtype=np.float64).reshape(-1, 2),
            action_indices=np.array(self.indices, dtype=np.int64),
            rewards=np.array(self.rewards),
            terminated=self.last.terminated,
            truncated=self.last.truncated,
            success=self.last.terminated,
        )

    def metrics(
        self, robot: str, episode: int, task: int, algorithm: str | None, source: str, version: int
    ) -> EpisodeMetrics:
        r = self.last
        return EpisodeMetrics(
            robot=robot,
            episode=episode,
            task_index=task,
            algorithm=algorithm,  # type: ignore[arg-type]
            policy_source=source,
            policy_version=version,
            steps=len(self.rewards),  # type: ignore[arg-type]
            total_reward=float(np.sum(self.rewards)),
            success=r.terminated,
            final_d=r.observation.d,
            final_omega_deg=r.observation.omega_deg,
            distance_driven=r.distance_driven,
            truncation_reason=r.truncation_reason,
        )
