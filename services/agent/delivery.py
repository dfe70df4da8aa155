"""The agent's side of exactly-once delivery, without a network (docs/reliability.md, "Nothing lost"):
every trajectory goes into the outbox before it is sent, stays there until the learner's receipt covers
it, and is resent while it does not; all of it at once when the learner (re)appears.

`put(payload)` publishes one encoded trajectory; the agent service gives it zenoh, a unit test a list.
The service calls `resend_due` from a thread of its own every `RESEND_PERIOD` s.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

from schemas.codec import encode
from schemas.messages import Trajectory, TrajectoryAck
from services.agent.outbox import Outbox
from services.agent.rollout import StopRequested

#: s between two looks at what is due for a resend.
RESEND_PERIOD = 0.25


class Delivery:
    def __init__(
        self,
        robot: str,
        outbox: Outbox,
        put: Callable[[bytes], None],
        stopping: Callable[[], bool] = lambda: False,
        log: logging.Logger | None = None,
    ):
        self.robot, self.outbox, self.put, self.stopping = robot, outbox, put, stopping
        self.log = log or logging.getLogger("sarl.agent")
        self.learner_alive = False
        self.busy = 0  # busy receipts heard

    def send(self, traj: Trajectory) -> bytes:
        """Keep `traj` (on disk first, with a state directory), then send it; returns its payload. While
        the outbox is full (the learner away too long) this waits; raises StopRequested on a stop."""
        full = lambda n: self.log.warning("%d trajectories unacknowledged: waiting for the learner", n)  # noqa: E731
        if not self.outbox.wait_for_room(self.stopping, full):
            raise StopRequested("stopped while waiting for the learner's receipts")
        payload = encode(traj)
        self.outbox.add(traj.run, traj.seq, payload, time.monotonic())
        self.put(payload)
        return payload

    def receipt(self, ack: TrajectoryAck) -> str | None:
        """Forget what a receipt covers; the reason to drop it instead (another robot's), if any."""
        if ack.robot != self.robot:
            return f"a receipt for robot {ack.robot} on {self.robot}'s key"
        if ack.busy:
            pending = self.outbox.back_off(time.monotonic())
            self.busy += 1
            self.log.warning("the learner is busy (it refused trajectories unread): %d kept, resent later", pending)
            return None
        self.outbox.acknowledge(ack)
        return None

    def learner(self, alive: bool) -> int:
        """The learner's liveliness token came or went; returns how many trajectories are now due again
        (all those pending, when it came back)."""
        self.learner_alive = alive
        if not alive or not self.outbox.pending:
            return 0
        self.outbox.resend_all()
        return len(self.outbox.pending)

    def resend_due(self, now: float) -> int:
        """Resend what is due while the learner is up (while it is away, its return resends everything);
        returns how many were sent."""
        if not self.learner_alive:
            return 0
        due = self.outbox.due(now)
        for payload in due:
            self.put(payload)
        return len(due)

    def wait_receipted(self) -> None:
        """Block until the learner has receipted every trajectory sent (`--sync`); StopRequested on a stop."""
        while not self.outbox.wait_empty(0.5):
            if self.stopping():
                raise StopRequested("stopped while waiting for the learner's receipts")

    def drain(self, timeout: float) -> int:
        """At the curriculum's end: wait up to `timeout` s for the last receipts (none when the learner is
        away or the agent stops); returns how many trajectories are still unacknowledged."""
        wait = timeout if self.learner_alive and not self.stopping() else 0.0
        if self.outbox.pending:
            self.outbox.wait_empty(wait)
        return len(self.outbox.pending)
