"""The learner's policies as the agent holds them, without a network: the newest per task, and the three
ways to get one (docs/reliability.md).

- `get` (asynchronous training, the default): the newest held; for a task with none yet the learner is
  asked once.
- `fresh` (evaluations): asked now, since the learner answers after the trajectories already sent (one
  queue), so an evaluation never runs a policy one update old; the newest held if it does not answer.
- `synced` (`sarl agent --sync`): asked until it answers, for a run that depends on its seed alone.

`ask(task, timeout)` is the learner's policy query (it raises QueryError); the agent service gives it
zenoh, a unit test a function.
"""

from __future__ import annotations

import contextlib
import logging
import threading
from collections.abc import Callable

from schemas.messages import PolicyParams
from services.agent.rollout import StopRequested
from services.policies import from_params
from services.queries import QueryError

#: s to wait for the learner's answer: at an evaluation, and for a task the agent holds nothing for yet.
FRESH_TIMEOUT, FIRST_TIMEOUT = 5.0, 1.0


class LatestPolicies:
    """The newest PolicyParams per task: a publication replaces the held one unless its version is older
    (a late or replayed message). Thread-safe: the learner's publications arrive on a callback thread."""

    def __init__(self) -> None:
        self._policies: dict[int, PolicyParams] = {}
        self._lock = threading.Lock()

    def offer(self, params: PolicyParams) -> bool:
        """Keep `params` if it is not older than what is held for its task; True if kept."""
        with self._lock:
            old = self._policies.get(params.task_index)
            if old is not None and params.version < old.version:
                return False
            self._policies[params.task_index] = params
            return True

    def get(self, task: int) -> PolicyParams | None:
        with self._lock:
            return self._policies.get(task)


class PolicyCache:
    def __init__(
        self,
        ask: Callable[[int, float], PolicyParams],
        drop: Callable[[str, str], None],
        stopping: Callable[[], bool] = lambda: False,
        pause: Callable[[float], object] = lambda s: None,
        log: logging.Logger | None = None,
    ):
        self.ask, self.drop, self.stopping, self.pause = ask, drop, stopping, pause
        self.log = log or logging.getLogger("sarl.agent")
        self.latest = LatestPolicies()

    def offer(self, params: PolicyParams) -> bool:
        """Keep a policy the agent can run (`from_params` accepts it), if it is the newest; count and drop
        any other under "learner/policy"."""
        try:
            from_params(params)
        except ValueError as exc:
            self.drop("learner/policy", f"unusable {params.algorithm} policy: {exc}")
            return False
        return self.latest.offer(params)

    def get(self, task: int) -> PolicyParams | None:
        held = self.latest.get(task)
        if held is not None:
            return held
        try:
            self.offer(self.ask(task, FIRST_TIMEOUT))
        except QueryError:
            return None
        return self.latest.get(task)

    def fresh(self, task: int) -> PolicyParams | None:
        with contextlib.suppress(QueryError):  # the newest held, then
            self.offer(self.ask(task, FRESH_TIMEOUT))
        return self.latest.get(task)

    def synced(self, task: int) -> PolicyParams | None:
        """Ask until the learner answers; raises StopRequested on a stop. An unusable answer is dropped and
        the one held is acted on."""
        while True:
            try:
                params = self.ask(task, FRESH_TIMEOUT)
            except QueryError as exc:
                if self.stopping():
                    raise StopRequested("stopped while waiting for the learner's policy") from exc
                self.log.warning("task %d: no policy from the learner (%s); asking again", task, exc)
                self.pause(0.5)
                continue
            self.offer(params)
            return self.latest.get(task)
