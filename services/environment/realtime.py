"""The real-time (teleop) rules, without a clock or a network of their own.

The robot moves on a fixed control grid; the latest velocity command wins, and a command older than
`timeout` seconds reads as zero velocity (a dead-man: the robot stops when its driver does). An episode
that ends is followed at once by the next one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from schemas.messages import MAX_COUNT, Action, ResetRequest, StepResult, TaskSpec, Twist

#: Real-time episodes are long drives: they end on reaching the target or leaving the arena, not on a count.
REALTIME_MAX_STEPS = 100_000


@dataclass
class CommandLatch:
    timeout: float = 0.5  # s
    _linear: float = 0.0
    _angular: float = 0.0
    _stamp: float = -math.inf

    def update(self, twist: Twist, now: float) -> None:
        """Keep the newest command (m/s, rad/s from linear.x and angular.z)."""
        self._linear, self._angular, self._stamp = twist.linear.x, twist.angular.z, now

    def command(self, now: float) -> tuple[float, float]:
        """(v_l, v_ω) to apply at time `now`: the latest command, or zero once it is stale."""
        if self.stale(now):
            return 0.0, 0.0
        return self._linear, self._angular

    def stale(self, now: float) -> bool:
        return now - self._stamp > self.timeout


def realtime_reset(robot: str, episode: int) -> ResetRequest:
    """The request that starts real-time episode `episode` (its seed is its number)."""
    return ResetRequest(robot=robot, episode=episode, seed=episode, max_steps=REALTIME_MAX_STEPS)


def next_episode(episode: int) -> int:
    """The episode after `episode`, wrapping to 0 past the wire's largest count (a client may have
    started episode MAX_COUNT)."""
    return 0 if episode >= MAX_COUNT else episode + 1


def next_tick(now: float, scheduled: float, period: float) -> float:
    """The tick after `scheduled` on a fixed grid; after a stall (a slow reset) the missed ticks are
    skipped rather than run in a burst."""
    return scheduled + period if now - scheduled < period else now + period


class RealtimeRobot:
    """The environment in real time (`sarl environment --mode realtime`, the teleop profile): only teleop
    drives; each method returns the StepResults the service publishes, all marked as teleop's."""

    def __init__(self, env, latch: CommandLatch | None = None):  # env: lockstep.LockstepEnv
        self.env, self.latch = env, latch or CommandLatch()

    def start(self) -> list[StepResult]:
        """The first episode, at once."""
        return [self._teleop(self.env.reset(realtime_reset(self.env.robot, 0)))]

    def command(self, twist: Twist, now: float) -> None:
        self.latch.update(twist, now)

    def task(self, task: TaskSpec) -> tuple[TaskSpec, list[StepResult]]:
        """Apply a task and restart the episode on it at once; ValueError for a task the core refuses."""
        applied = self.env.set_task(task)
        return applied, [self._teleop(self.env.reset(realtime_reset(self.env.robot, next_episode(self.env.episode))))]

    def tick(self, now: float) -> list[StepResult]:
        """One control period: the next episode once one has ended, else a step with the newest command."""
        last = self.env.core.last
        if last is None:
            return []
        if last.terminated or last.truncated:
            return [self._teleop(self.env.reset(realtime_reset(self.env.robot, next_episode(self.env.episode))))]
        linear, angular = self.latch.command(now)
        action = Action(robot=self.env.robot, episode=self.env.episode, step=last.step, linear=linear, angular=angular)
        return [self._teleop(self.env.step(action))]

    @staticmethod
    def _teleop(result: StepResult) -> StepResult:
        return result.model_copy(update={"controlled_by": "teleop"})
