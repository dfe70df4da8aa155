"""The learner's journal: every trajectory the hub took since its last checkpoint, on disk before its
receipt goes out, so that a learner killed at any moment comes back, from its checkpoint plus the
journal, with every trajectory it acknowledged (docs/reliability.md, "Nothing lost").

`<checkpoint_dir>/journal.log` is a `RecordLog` of encoded Trajectory messages. Replaying it through
`LearnerHub.consume` rebuilds exactly the state the learner had: the learners draw no random numbers and
the hub's exactly-once bookkeeping is rebuilt with it, so a trajectory also in the checkpoint counts as a
duplicate, not twice. A checkpoint into the directory empties the journal; a swap is checkpointed at once,
so a journal never spans two active algorithms.
"""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass, field

import numpy as np

from schemas.codec import CodecError, decode, encode
from schemas.messages import PolicyParams, Trajectory, TrajectoryAck
from services.learner.hub import LearnerHub, Refused
from services.records import RecordLog

JOURNAL_NAME = "journal.log"
#: What a trajectory's consumption may raise and the learner survives (the service counts it a drop).
LEARNING_ERRORS = (Refused, ValueError, ArithmeticError, np.linalg.LinAlgError)


class Journal:
    def __init__(self, directory: str | os.PathLike, sync: bool = True):
        self.log = RecordLog(os.path.join(directory, JOURNAL_NAME), sync)

    @property
    def pending(self) -> int:
        """Trajectories on disk from before this process started, not replayed yet."""
        return len(self.log.records)

    def replay(self, hub: LearnerHub) -> int:
        """Feed the journal's trajectories to `hub` in order; returns how many. ValueError naming the file
        if a whole record does not decode (a torn last record was already cut off on opening)."""
        records, self.log.records = self.log.records, []
        for i, payload in enumerate(records):
            try:
                traj = decode(Trajectory, payload)
            except CodecError as exc:
                raise ValueError(f"{self.log.path}: record {i} is not a trajectory ({exc})") from exc
            with contextlib.suppress(*LEARNING_ERRORS):  # as the first time: its seq is taken all the same
                hub.consume(traj)
        return len(records)

    def record(self, traj: Trajectory) -> None:
        self.log.append(encode(traj))

    def checkpointed(self) -> None:
        """Everything journaled is in the checkpoint just written: start an empty journal."""
        self.log.clear()

    def close(self) -> None:
        self.log.close()


@dataclass
class Taken:
    """What taking one trajectory did: whether it was new, the policies to publish, the receipt to send,
    and why it was not learned from (`drop` names the counter, `reason` says why), if it was not."""

    new: bool
    receipt: TrajectoryAck
    policies: list[PolicyParams] = field(default_factory=list)
    drop: str = ""
    reason: str = ""


def take(hub: LearnerHub, traj: Trajectory, journal: Journal | None) -> Taken:
    """The learner's exactly-once step (docs/reliability.md, "Nothing lost"): consume, journal it if new
    (on disk before the receipt, so an acknowledged trajectory survives a crash), and make its receipt.
    A refused or unlearnable trajectory is taken all the same, and its receipt says so."""
    new, policies, drop, reason = not hub.applied(traj), [], "", ""
    try:
        policies = hub.consume(traj)
    except Refused as exc:
        drop, reason = "refused trajectory", str(exc)
    except LEARNING_ERRORS as exc:  # a bad batch must not kill the run
        drop, reason = "unlearnable trajectory", str(exc)
    if new and journal is not None:
        journal.record(traj)
    receipt = hub.receipt(traj, refused=drop == "refused trajectory")
    return Taken(new, receipt, policies, drop, reason)
