"""The lockstep rules: the environment as a function from wire messages to wire messages, no network.

`LockstepEnv` takes a `ResetRequest` and `Action`s and answers each with a `StepResult`, exactly as the
environment service does in lockstep mode (the service is this plus decode and publish). In process it is
the `step` of `services.agent.rollout.rollout`, so the agent, the benchmarks and the experiments run
episodes through the same code over zenoh and without it.

An Action is applied only if it is the next one of the current episode; anything else is refused with a
`ActionRefused` whose reason names a drop counter ("stale action", "action after episode end", "bad action").
"""

from __future__ import annotations

import numpy as np

from schemas.errors import SarlError
from schemas.messages import Action, ResetRequest, StepResult, TaskSpec
from services.environment.core import RescueEnvCore


class ActionRefused(SarlError, ValueError):
    """An Action that must not be applied. `reason` is the name of the counter it is dropped under."""

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


class WrongTask(SarlError):
    """A reset for an episode of another task than the one in force: the environment restarted on its
    default since the task was applied, say. The agent applies its task again and retries."""


def task_refusal(request: ResetRequest, task: TaskSpec) -> str | None:
    """Why a reset must not start an episode on `task`, or None: it names the task it is for
    (`task_digest`) and that is another task."""
    running = task.digest() if request.task_digest else ""
    if running != request.task_digest:
        return (
            f"reset refused: the environment runs task {task.name!r} ({running}), not the episode's "
            f"({request.task_digest}): apply the episode's task first"
        )
    return None


def lockstep_refusal(
    action_episode: int, action_step: int, episode: int, last_step: int | None, ended: bool
) -> str | None:
    """Why an Action must not be applied (a counter name), or None if it is the current episode's next one.

    last_step is the step count of the latest result (None before the first reset).
    """
    if last_step is None or action_episode != episode or action_step != last_step:
        return "stale action"  # not for this episode or step: a replay or a late one
    if ended:
        return "action after episode end"
    return None


class LockstepEnv:
    """Episodes of one robot's environment core, driven by wire messages."""

    def __init__(self, core: RescueEnvCore, robot: str):
        self.core, self.robot = core, robot
        self.episode = -1

    def set_task(self, task: TaskSpec) -> TaskSpec:
        """Apply a task's dynamics from the next reset on; ValueError for a task the core cannot run."""
        return self.core.set_task(task)

    def reset(self, request: ResetRequest) -> StepResult:
        """Start episode `request.episode`; WrongTask for an episode of another task, ValueError/RuntimeError
        when the start cannot be placed."""
        refusal = task_refusal(request, self.core.task)
        if refusal is not None:
            raise WrongTask(refusal)
        start = None if request.start is None else (request.start.x, request.start.y, request.start.yaw)
        target = None if request.target is None else (request.target.x, request.target.y)
        outcome = self.core.reset(np.random.default_rng(request.seed), request.mode, start, target, request.max_steps)
        self.episode = request.episode
        return outcome.as_message(self.robot, self.episode, self.core.task.index)

    def step(self, action: Action) -> StepResult:
        """Apply the next action of the current episode, or raise ActionRefused."""
        last = self.core.last
        refusal = lockstep_refusal(
            action.episode,
            action.step,
            self.episode,
            None if last is None else last.step,
            last is not None and (last.terminated or last.truncated),
        )
        if refusal is not None:
            raise ActionRefused(refusal)
        if self.core.mode == "discrete":
            if action.discrete is None:
                raise ActionRefused("bad action", "a discrete episode needs Action.discrete")
            outcome = self.core.step_discrete(action.discrete)
        else:
            outcome = self.core.step(action.linear, action.angular)
        return outcome.as_message(self.robot, self.episode, self.core.task.index)
