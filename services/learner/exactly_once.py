"""The exactly-once rule of the learner, without a network (docs/reliability.md, "Nothing lost").

Each agent run numbers its trajectories 0, 1, 2, ... (`Trajectory.seq`, with `Trajectory.run` naming the
run). Per run (a *stream*, "robot/run") the ledger keeps a watermark, every seq below it applied, and the
applied seqs above it. A trajectory whose seq is among them is a duplicate; any other is applied, in
whatever order it comes, so a resent trajectory fills its gap (the agent resends what `receipt` has not
covered). Only when a run's applied seqs above its watermark pass MAX_AHEAD is the oldest gap given up,
and its seqs counted as lost.
"""

from __future__ import annotations

from schemas.messages import MAX_ACKED, Trajectory, TrajectoryAck

#: Applied seqs one run may have above its watermark (trajectories that overtook a missing one) before
#: the missing ones are given up as lost.
MAX_AHEAD = 4096


def stream_of(traj: Trajectory) -> str:
    """The agent run a trajectory belongs to, as the ledger names it: "robot/run"."""
    return f"{traj.robot}/{traj.run}"


class SeqLedger:
    def __init__(self) -> None:
        self.watermark: dict[str, int] = {}  # per stream: every seq below it applied
        self.ahead: dict[str, set[int]] = {}  # per stream: applied seqs above its watermark
        self.lost = 0  # seqs given up: never applied, never to be

    def knows(self, stream: str) -> bool:
        return stream in self.watermark

    @property
    def streams(self) -> int:
        return len(self.watermark)

    def applied(self, traj: Trajectory) -> bool:
        """True if this run's trajectory of this seq was taken already."""
        stream = stream_of(traj)
        return traj.seq < self.watermark.get(stream, 0) or traj.seq in self.ahead.get(stream, ())

    def mark(self, traj: Trajectory) -> None:
        """Record `traj`'s seq as applied (the caller checked `applied` first)."""
        stream = stream_of(traj)
        mark, ahead = self.watermark.get(stream, 0), self.ahead.setdefault(stream, set())
        ahead.add(traj.seq)
        if len(ahead) > MAX_AHEAD:  # give the oldest gap up: its seqs will never be learned from
            lowest = min(ahead)
            self.lost += lowest - mark
            mark = lowest
        while mark in ahead:
            ahead.discard(mark)
            mark += 1
        self.watermark[stream] = mark
        if not ahead:
            del self.ahead[stream]

    def missing(self) -> int:
        """Seqs below some applied one that have not come yet (a resend should bring them)."""
        return sum(max(a) + 1 - self.watermark[s] - len(a) for s, a in self.ahead.items())

    def receipt(self, traj: Trajectory, refused: bool = False) -> TrajectoryAck:
        """What the agent run of `traj` may forget: every seq below the watermark, those applied above it,
        and `traj`'s own if it was refused for good (a resend would be refused again)."""
        stream = stream_of(traj)
        seqs = {traj.seq} if refused else set()
        seqs |= set(sorted(self.ahead.get(stream, ()))[: MAX_ACKED - len(seqs)])
        mark = self.watermark.get(stream, 0)
        return TrajectoryAck(robot=traj.robot, run=traj.run, applied_through=mark, seqs=tuple(sorted(seqs)))

    # ------------------------------------------------------------------ in a checkpoint's hub.json

    def state(self) -> dict:
        """The ledger's part of hub.json (field names as checkpoints have always had them)."""
        ahead = {stream: sorted(seqs) for stream, seqs in self.ahead.items()}
        return {"next_seq": dict(self.watermark), "ahead": ahead, "lost": self.lost}

    @classmethod
    def from_state(cls, meta: dict) -> SeqLedger:
        ledger = cls()
        ledger.watermark = {str(k): int(v) for k, v in meta["next_seq"].items()}
        ledger.ahead = {stream: set(seqs) for stream, seqs in meta.get("ahead", {}).items() if seqs}
        ledger.lost = int(meta["lost"])
        return ledger
