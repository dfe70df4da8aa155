"""The agent's outbox: every trajectory sent and not yet covered by the learner's receipt
(`TrajectoryAck`), resent until it is (docs/reliability.md, "Nothing lost").

With a path (`sarl agent --state-dir`) the outbox is a `RecordLog` on disk, so a restarted agent resends
what its previous process had not seen acknowledged. A trajectory is on disk before it is first sent. The
log holds two kinds of msgpack record, ``["sent", run, seq, payload]`` and ``["taken", run, through,
seqs]``; it is rewritten with only what is still pending when the receipts outnumber it.

A pending trajectory is resent `resend_after` s after it was sent, then at doubling intervals up to
`max_backoff` s, and at once when the learner (re)appears (`resend_all`); a busy receipt from the learner
(it refused some unread) doubles every interval (`back_off`). The learner applies each seq of
a run once, so a resend of one it already took costs a duplicate count, nothing more. The outbox holds at
most `limit` trajectories: `wait_for_room` holds the agent back while the learner is away that long.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from dataclasses import dataclass

import msgpack

from schemas.messages import TrajectoryAck
from services.record_log import RecordLog

#: The most trajectories an agent keeps unacknowledged before it waits for the learner (about 10 minutes of
#: training at one trajectory every 0.5 s; at 10-20 kB each, well under 100 MB).
MAX_PENDING = 1000


@dataclass
class _Pending:
    payload: bytes
    due: float  # time.monotonic() of the next resend
    interval: float


class Outbox:
    def __init__(
        self,
        path: str | os.PathLike | None = None,
        resend_after: float = 2.0,
        max_backoff: float = 30.0,
        limit: int = MAX_PENDING,
    ):
        self.resend_after, self.max_backoff, self.limit = resend_after, max_backoff, limit
        self.pending: dict[tuple[str, int], _Pending] = {}
        self.resent = 0
        self._receipts = 0  # "taken" records in the log since it was last rewritten
        self._lock = threading.Condition()
        self.log = RecordLog(path) if path is not None else None
        if self.log is not None:
            self._load(self.log.records)
            self.log.records = []

    def _load(self, records: list[bytes]) -> None:
        """Rebuild the pending set from the log; every one is due at once (the learner may have lost it)."""
        for raw in records:
            kind, run, number, rest = msgpack.unpackb(raw)
            if kind == "sent":
                self.pending[(run, number)] = _Pending(rest, 0.0, self.resend_after)
            else:
                self._forget(run, number, rest)
                self._receipts += 1

    def add(self, run: str, seq: int, payload: bytes, now: float) -> None:
        """Keep a trajectory (on disk first, when the outbox has a path) before it is sent."""
        with self._lock:
            if self.log is not None:
                self.log.append(msgpack.packb(["sent", run, seq, payload]))
            self.pending[(run, seq)] = _Pending(payload, now + self.resend_after, self.resend_after)

    def acknowledge(self, ack: TrajectoryAck) -> int:
        """Forget what `ack` covers; returns how many pending trajectories that was."""
        with self._lock:
            removed = self._forget(ack.run, ack.applied_through, ack.seqs)
            if removed and self.log is not None:
                # not fsynced: a receipt lost in a crash only costs a resend, which the learner drops
                self.log.append(msgpack.packb(["taken", ack.run, ack.applied_through, list(ack.seqs)]), sync=False)
                self._receipts += 1
                if self._receipts > max(64, len(self.pending)):
                    self._compact()
            self._lock.notify_all()
            return removed

    def _forget(self, run: str, through: int, seqs) -> int:
        listed = set(seqs)
        gone = [k for k in self.pending if k[0] == run and (k[1] < through or k[1] in listed)]
        for k in gone:
            del self.pending[k]
        return len(gone)

    def _compact(self) -> None:
        assert self.log is not None
        self.log.rewrite(msgpack.packb(["sent", run, seq, p.payload]) for (run, seq), p in sorted(self.pending.items()))
        self._receipts = 0

    def due(self, now: float) -> list[bytes]:
        """The payloads to resend now, oldest first; each is rescheduled at twice its last interval."""
        with self._lock:
            out = []
            for _key, p in sorted(self.pending.items()):
                if p.due <= now:
                    p.interval = min(2 * p.interval, self.max_backoff)
                    p.due = now + p.interval
                    out.append(p.payload)
            self.resent += len(out)
            return out

    def back_off(self, now: float) -> int:
        """The learner is busy (it refused trajectories unread): every pending one waits at least twice its
        last interval before its next resend (up to `max_backoff`). Returns how many are pending."""
        with self._lock:
            for p in self.pending.values():
                p.interval = min(2 * p.interval, self.max_backoff)
                p.due = max(p.due, now + p.interval)
            return len(self.pending)

    def resend_all(self) -> None:
        """Make every pending trajectory due now (the learner has just appeared)."""
        with self._lock:
            for p in self.pending.values():
                p.due, p.interval = 0.0, self.resend_after

    def wait_for_room(self, stop: Callable[[], bool], on_wait: Callable[[int], None] | None = None) -> bool:
        """Block while the outbox is full; False if `stop()` became true first."""
        with self._lock:
            if len(self.pending) >= self.limit and on_wait is not None:
                on_wait(len(self.pending))
            while len(self.pending) >= self.limit:
                if stop():
                    return False
                self._lock.wait(0.2)
            return True

    def wait_empty(self, timeout: float) -> bool:
        """Block until every trajectory is acknowledged or `timeout` s passed; True if empty."""
        with self._lock:
            return self._lock.wait_for(lambda: not self.pending, timeout)

    def close(self) -> None:
        if self.log is not None:
            self.log.close()
