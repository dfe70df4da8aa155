"""The lockstep environment shared with teleop, without a network: who drives is `mux.VelocityMux`'s
rule, and each method returns the StepResults the service publishes.

- A teleop Twist while the agent drives takes the robot over at once. The agent's episode in progress
  is answered with one StepResult marked `truncation_reason = "preempted"` (the agent abandons that
  episode, never sends it), and a teleop drive starts where the robot stands.
- While teleop holds the robot, `tick` (the service calls it on the control clock) applies the newest
  Twist, zero once it is `CommandLatch.timeout` old; the agent's Actions are refused (a late one of the
  preempted episode is answered with its preempted result again) and its resets are refused with
  `mux.TELEOP_HOLDS`, so it waits.
- Once teleop has been silent for its timeout, the robot is the agent's again: its next reset starts a
  new episode.
"""

from __future__ import annotations

from schemas.messages import Action, Point2D, Pose2D, ResetRequest, StepResult, Twist
from services.environment.lockstep import ActionRefused, LockstepEnv
from services.environment.mux import TELEOP_HOLDS, VelocityMux
from services.environment.realtime import REALTIME_MAX_STEPS, CommandLatch, next_episode, realtime_reset


class SharedRobot:
    def __init__(self, env: LockstepEnv, mux: VelocityMux | None = None, latch: CommandLatch | None = None):
        self.env, self.mux, self.latch = env, mux or VelocityMux(), latch or CommandLatch()
        self.teleop_holds = False
        self._preempted: StepResult | None = None  # the answer to the agent's episode that teleop cut short
        self.takeovers = 0

    @property
    def robot(self) -> str:
        return self.env.robot

    def command(self, twist: Twist, now: float) -> list[StepResult]:
        """A teleop Twist received at `now` (s, monotonic)."""
        self.latch.update(twist, now)
        self.mux.heard("teleop", now)
        if self.teleop_holds or self.mux.holder(now) != "teleop":
            return []
        return self._take_over()

    def _take_over(self) -> list[StepResult]:
        self.teleop_holds, self.takeovers = True, self.takeovers + 1
        out, last = [], self.env.core.last
        if last is not None and not (last.terminated or last.truncated):
            cut = last.as_message(self.robot, self.env.episode, self.env.core.task.index)
            self._preempted = cut.model_copy(
                update={
                    "step": last.step + 1,
                    "truncated": True,
                    "truncation_reason": "preempted",
                    "reward": 0.0,
                    "controlled_by": "teleop",
                }
            )
            out.append(self._preempted)
        out.append(self._teleop(self._drive_from_here()))
        return out

    def _drive_from_here(self) -> StepResult:
        """A teleop drive that starts where the robot stands (or, if that pose cannot start an episode,
        from a drawn one)."""
        episode = next_episode(self.env.episode)
        if self.env.core.last is not None:
            x, y, yaw = self.env.core.sim.pose()
            tx, ty = self.env.core.last.target
            here = ResetRequest(
                robot=self.robot,
                episode=episode,
                seed=episode,
                start=Pose2D(x=x, y=y, yaw=yaw),
                target=Point2D(x=tx, y=ty),
                max_steps=REALTIME_MAX_STEPS,
            )
            try:
                return self.env.reset(here)
            except (ValueError, RuntimeError):
                pass
        return self.env.reset(realtime_reset(self.robot, episode))

    def action(self, action: Action) -> list[StepResult]:
        """An agent's Action: stepped when the agent drives; raises ActionRefused otherwise."""
        if not self.teleop_holds:
            return [self.env.step(action)]
        cut = self._preempted
        if cut is not None and action.episode == cut.episode:
            return [cut]  # it had not seen the preemption yet: tell it again
        raise ActionRefused("action while teleop holds the robot")

    def reset_refusal(self) -> str | None:
        """Why an agent's reset must wait (None when the agent drives)."""
        return TELEOP_HOLDS if self.teleop_holds else None

    def tick(self, now: float) -> list[StepResult]:
        """One control period while teleop holds the robot: release it, or apply the newest command."""
        if not self.teleop_holds:
            return []
        if self.mux.holder(now) != "teleop":
            self.teleop_holds, self._preempted = False, None
            return []
        last = self.env.core.last
        if last is None or last.terminated or last.truncated:
            return [self._teleop(self.env.reset(realtime_reset(self.robot, next_episode(self.env.episode))))]
        linear, angular = self.latch.command(now)
        step = Action(robot=self.robot, episode=self.env.episode, step=last.step, linear=linear, angular=angular)
        return [self._teleop(self.env.step(step))]

    @staticmethod
    def _teleop(result: StepResult) -> StepResult:
        return result.model_copy(update={"controlled_by": "teleop"})
