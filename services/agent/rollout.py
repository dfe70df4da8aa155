"""One rollout: run a policy for one episode on an environment and record it as a `Trajectory`.

`rollout` is the only episode loop in sarl. The agent service runs it over zenoh (`link.RemoteEnv`: a
reset query, then an Action out and a StepResult back per step), and the in-process runners, the
benchmarks and the experiments run it on `services.environment.lockstep.LockstepEnv`, the same rules the
environment service applies. Either way the result is the Trajectory a learner's `consume` takes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from schemas.errors import SarlError
from schemas.keys import DEFAULT_ROBOT
from schemas.messages import (
    READING_FIELDS,
    Action,
    EpisodeMetrics,
    Point2D,
    Pose2D,
    ResetRequest,
    StepResult,
    Trajectory,
)
from services.policies import ParameterExploringPolicy, Policy


class Env(Protocol):
    """An environment driven by wire messages: a reset, then one StepResult per Action."""

    def reset(self, request: ResetRequest) -> StepResult: ...
    def step(self, action: Action) -> StepResult: ...


class EpisodeLost(SarlError, RuntimeError):
    """The environment stopped answering mid-episode (killed, hung, or the episode reset under us): the
    episode cannot be completed and is abandoned, never sent as a trajectory."""


class Preempted(EpisodeLost):
    """A higher-priority velocity source (teleop) took the robot over mid-episode (environment/mux.py):
    the episode is abandoned, and the next waits until control comes back."""


class StopRequested(SarlError, RuntimeError):
    """The rollout was asked to stop before its episode ended."""


@dataclass(frozen=True)
class EpisodeTag:
    """What a trajectory says about where it came from (the Trajectory's bookkeeping fields)."""

    robot: str = DEFAULT_ROBOT
    episode: int = 0
    seq: int = 0
    run: str = ""
    task: int = 0
    source: str = "learned"  # which policy acted: learned, user, mix, random, teleop
    algorithm: str | None = None
    version: int = -1


def rollout(
    env: Env,
    policy: Policy,
    rng: np.random.Generator,
    tag: EpisodeTag,
    seed: int,
    max_steps: int | None = None,
    start: tuple[float, float, float] | None = None,
    target: tuple[float, float] | None = None,
    stop: Callable[[], bool] | None = None,
) -> Trajectory:
    """One episode of `policy` from the start drawn by `seed` (or the given start and target).

    The episode runs in the policy's mode. Actions are recorded as the policy chose them (a Gaussian
    policy's sample, before the environment clips it); a discrete action's (v_l, v_ω) is the command the
    environment applied. A parameter-exploring policy runs its `draw` for the whole episode, and the
    trajectory carries its z (`parameter_noise`). Raises StopRequested when `stop()` turns true, and
    whatever `env` raises.
    """
    request = ResetRequest(
        robot=tag.robot,
        episode=tag.episode,
        seed=seed,
        mode=policy.mode,
        max_steps=max_steps,
        start=None if start is None else Pose2D(x=start[0], y=start[1], yaw=start[2]),
        target=None if target is None else Point2D(x=target[0], y=target[1]),
    )
    noise = None
    if isinstance(policy, ParameterExploringPolicy):  # PGPE: one perturbation of θ for the whole episode
        policy, noise = policy.draw(rng)
    result = env.reset(request)
    states, bins, readings = [_state(result)], [_bins(result)], [_readings(result)]
    actions: list[tuple[float, float]] = []
    indices: list[int] = []
    rewards: list[float] = []
    while not (result.terminated or result.truncated):
        if stop is not None and stop():
            raise StopRequested(f"episode {tag.episode} stopped at step {result.step}")
        command = policy.act(result.observation, rng)
        result = env.step(
            Action(
                robot=tag.robot,
                episode=tag.episode,
                step=result.step,
                linear=command.linear,
                angular=command.angular,
                discrete=command.discrete,
            )
        )
        if result.truncation_reason == "preempted":
            raise Preempted(f"episode {tag.episode} preempted at step {result.step} by {result.controlled_by}")
        continuous = command.discrete is None
        actions.append(
            (command.linear, command.angular) if continuous else (result.applied_linear, result.applied_angular)
        )
        indices.append(-1 if continuous else command.discrete)
        rewards.append(result.reward)
        states.append(_state(result))
        bins.append(_bins(result))
        readings.append(_readings(result))
    return Trajectory(
        robot=tag.robot,
        episode=tag.episode,
        seq=tag.seq,
        run=tag.run,
        task_index=tag.task,
        mode=policy.mode,
        policy_source=tag.source,  # type: ignore[arg-type]
        policy_algorithm=tag.algorithm,  # type: ignore[arg-type]
        policy_version=tag.version,
        states=np.array(states),
        discrete_states=np.array(bins, dtype=np.int64),
        actions=np.array(actions, dtype=np.float64).reshape(-1, 2),
        action_indices=np.array(indices, dtype=np.int64),
        rewards=np.array(rewards, dtype=np.float64),
        readings=np.array(readings, dtype=np.float64),
        terminated=result.terminated,
        truncated=result.truncated,
        success=result.terminated,
        truncation_reason=result.truncation_reason,
        distance_driven=result.distance_driven,
        parameter_noise=noise,
    )


def episode_metrics(t: Trajectory, evaluation: str = "") -> EpisodeMetrics:
    """The per-episode summary of a trajectory (`evaluation`: its phase, "" for a training episode)."""
    return EpisodeMetrics(
        evaluation=evaluation,  # type: ignore[arg-type]
        robot=t.robot,
        episode=t.episode,
        task_index=t.task_index,
        algorithm=t.policy_algorithm,
        policy_source=t.policy_source,
        policy_version=t.policy_version,
        steps=t.horizon,
        total_reward=float(t.rewards.sum()),
        success=t.success,
        final_d=float(t.states[-1, 0]),
        final_omega_deg=float(t.states[-1, 1]),
        distance_driven=t.distance_driven,
        truncation_reason=t.truncation_reason,
    )


def _state(r: StepResult) -> tuple[float, float]:
    return r.observation.d, r.observation.omega_deg


def _readings(r: StepResult) -> tuple[float, ...]:
    """The observation's readings beyond (d, ω), in the order of READING_FIELDS (visible as 0 or 1)."""
    return tuple(float(getattr(r.observation, f)) for f in READING_FIELDS)


def _bins(r: StepResult) -> tuple[int, int, int, int]:
    o = r.observation
    return o.d_bin, o.omega_bin, o.beta_bin, o.zeta_bin
