"""The learner's journal: every trajectory the core took since its last checkpoint, on disk before its
receipt goes out, so that a learner killed at any moment comes back, from its checkpoint plus the
journal, with every trajectory it acknowledged (docs/reliability.md, "Nothing lost").

`<checkpoint_dir>/journal.log` is a `RecordLog` of encoded Trajectory messages. Replaying it through
`LearnerCore.take` rebuilds exactly the state the learner had: the learners draw no random numbers and
the core's exactly-once bookkeeping is rebuilt with it, so a trajectory also in the checkpoint counts as a
duplicate, not twice. A checkpoint into the directory empties the journal; a swap is checkpointed at once,
so a journal never spans two active algorithms.
"""

from __future__ import annotations

import os
from collections.abc import Callable

from schemas.codec import CodecError, decode, encode
from schemas.messages import Trajectory
from services.record_log import RecordLog

JOURNAL_NAME = "journal.log"


class Journal:
    def __init__(self, directory: str | os.PathLike, sync: bool = True):
        self.log = RecordLog(os.path.join(directory, JOURNAL_NAME), sync)

    @property
    def pending(self) -> int:
        """Trajectories on disk from before this process started, not replayed yet."""
        return len(self.log.records)

    def replay(self, take: Callable[[Trajectory], object]) -> int:
        """Feed the journal's trajectories to `take` (`LearnerCore.take`, which swallows what a learner
        may raise, as it did the first time) in order; returns how many. ValueError naming the file if a
        whole record does not decode (a torn last record was already cut off on opening)."""
        records, self.log.records = self.log.records, []
        for i, payload in enumerate(records):
            try:
                traj = decode(Trajectory, payload)
            except CodecError as exc:
                raise ValueError(f"{self.log.path}: record {i} is not a trajectory ({exc})") from exc
            take(traj)  # as the first time: its seq is taken all the same, whatever the learner makes of it
        return len(records)

    def record(self, traj: Trajectory) -> None:
        self.log.append(encode(traj))

    def checkpointed(self) -> None:
        """Everything journaled is in the checkpoint just written: start an empty journal."""
        self.log.clear()

    def close(self) -> None:
        self.log.close()
