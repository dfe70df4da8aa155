"""The environment service seen from the agent: an `Env` over zenoh (reset by query, then an Action out
and a StepResult back per step). The agent's rollout runs on it exactly as it runs in process."""

from __future__ import annotations

import time

from schemas import keys
from schemas.codec import encode
from schemas.messages import Action, ResetRequest, StepResult
from services.agent.rollout import EpisodeLost
from services.inbox import Inbox
from services.queries import QueryError, ask_again
from services.runtime import ServiceRuntime

#: StepResults the agent holds unpulled; older ones are pushed out (only its own step's result counts, and
#: in lockstep at most two wait at once). Few, as each may be as big as the agent's receive limit (4 MiB).
STATES_HELD = 4


class StepTimeout(EpisodeLost):
    """The environment did not answer an action in time (killed, hung, or the episode was reset)."""


class ResetFailed(EpisodeLost):
    """The environment did not start the episode (no answer, or an error reply)."""


class RemoteEnv:
    def __init__(
        self, rt: ServiceRuntime, robot: str, inbox: Inbox, step_timeout: float = 5.0, reset_timeout: float = 10.0
    ):
        self.rt, self.robot, self.inbox = rt, robot, inbox
        self.step_timeout, self.reset_timeout = step_timeout, reset_timeout
        self.task_digest = ""  # the task the agent applied last (TaskSpec.digest()): every reset names it
        self._action_pub = rt.publisher(keys.env_action(robot), express=True)
        # the newest only: states come while the agent pulls none (teleop drives, the agent waits for the
        # learner), and a full fifo would hold back the session's every key, receipts and replies with it
        inbox.subscribe(keys.env_state(robot), self._result, newest=STATES_HELD)

    def _result(self, sample) -> StepResult | None:
        return self.rt.decode_or_drop(StepResult, sample.payload, "env/state")

    def reset(self, request: ResetRequest) -> StepResult:
        """Start the episode; while nobody answers (an environment restarting, its link coming back) ask
        again until `reset_timeout` s have passed, and while teleop holds the robot, until it lets go.
        Raises ResetFailed, also when the environment runs another task than `task_digest` (`wrong_task`)."""
        if self.task_digest and not request.task_digest:
            request = request.model_copy(update={"task_digest": self.task_digest})
        told = []

        def teleop_holds(exc: QueryError) -> bool:
            if exc.code == "teleop_holds" and not told:
                self.rt.log.info("the robot is held (%s): waiting until it is let go", exc.text)
                told.append(exc)
            return exc.code == "teleop_holds"

        ask = lambda left: self.rt.query(keys.env_reset(self.robot), request, StepResult, left)  # noqa: E731
        try:
            return ask_again(ask, self.reset_timeout, lambda: self.rt.stopping, self.rt.stop_event.wait,
                             interval=0.1, waiting=teleop_holds)  # fmt: skip
        except QueryError as exc:
            raise ResetFailed(f"reset of episode {request.episode} failed: {exc}") from exc

    def step(self, action: Action) -> StepResult:
        """Publish `action` and return the StepResult of the step it asks for; older results (a reset's
        step 0, a replay) are skipped and counted. Raises StepTimeout."""
        self._action_pub.put(encode(action))
        deadline = time.monotonic() + self.step_timeout
        while (left := deadline - time.monotonic()) > 0:
            result = self.inbox.next(timeout=left)
            if result is None:
                if self.rt.stopping:
                    break
                continue
            if result.episode == action.episode and result.step == action.step + 1:
                return result
            if result.step != 0:  # step 0 is the reset's result, already had as the query reply
                self.rt.dropped["unexpected state"] += 1
        raise StepTimeout(
            f"no StepResult for episode {action.episode} step {action.step + 1} within {self.step_timeout} s"
        )
