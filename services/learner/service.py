"""The learner service: consumes trajectories, fits the active algorithm, publishes policies.

Its keys are `learner` in schemas/topology.toml. Trajectories, policy queries and control commands go
through one inbox, worked by the main thread, so a swap falls between two trajectories: none is lost or
applied twice. The rules (exactly-once, swap, checkpoint) are in `core.py`; this shell decodes and encodes.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from pathlib import Path

import zenoh

from schemas import keys
from schemas.messages import LearnerCommand, LearnerStatus, PolicyParams, PolicyQuery, Trajectory, TrajectoryAck
from services.inbox import Asked, Heard, Inbox, job_name
from services.learner.core import LearnerCore
from services.learner.journal import Journal
from services.learner.persistence import named_checkpoint
from services.queries import reply_error, reply_ok
from services.runtime import ServiceRuntime

SERVICE = "learner"
#: The payload bytes of trajectories received and not yet taken that the learner holds (`sarl learner
#: --max-held-mib`): one of the longest (8 MB) and room for a second; a backlog of ordinary ones (10-20 kB
#: each) fits a thousand. Past it a trajectory is refused unread and its robot told the learner is busy.
MAX_HELD_BYTES = 16 * 1024 * 1024


@dataclass(frozen=True)
class PolicyAsk:
    """A query for a task's policy, as its key says: `sarl/learner/policy/<algorithm or *>/<task>`."""

    algorithm: str | None  # None: whichever is active
    task: int
    descriptor: tuple[float, ...] = ()  # the task's descriptor, when the asker sent one (PolicyQuery)


class LearnerService:
    def __init__(
        self,
        rt: ServiceRuntime,
        core: LearnerCore,
        checkpoint_dir: Path | None = None,
        checkpoint_every: int = 100,
        journal: Journal | None = None,
        max_held_bytes: int = MAX_HELD_BYTES,
    ):
        self.rt, self.core, self.checkpoint_dir, self.journal = rt, core, checkpoint_dir, journal
        self.checkpoint_every = checkpoint_every
        self.receipts = 0  # TrajectoryAcks sent
        self.owed_busy: set[str] = set()  # robots whose trajectories were refused unread, to be told so
        # callbacks only enqueue, unbounded in number: an agent's backlog after an outage is taken whole, and
        # decoded here one at a time, so a query behind it is not held up by its decoding; queries go first.
        # What the trajectories waiting may hold is capped in bytes: past it they are refused unread (busy)
        self.inbox = Inbox(rt, "direct", capacity=0)
        self.inbox.subscribe_messages(keys.AGENT_TRAJECTORY_ALL, Trajectory, "agent/trajectory",
                                      max_bytes=max_held_bytes, refuse=self._refused_unread)  # fmt: skip
        self.inbox.serve_messages(keys.LEARNER_CONTROL, LearnerCommand, "learner/control")
        self.inbox.serve(keys.LEARNER_POLICY_ALL, self._policy_ask)
        rt.figures = lambda: {"consumed": core.consumed, "duplicates": core.duplicates, "lost": core.lost,
                              "awaiting_resend": core.missing(), "receipts_sent": self.receipts,
                              "stale": core.stale, "policy_version": core.version, "checks": core.verdicts.checks,
                              "tasks_solved": sum(core.verdicts.ended.values()),
                              "tasks_unsolved": sum(not s for s in core.verdicts.ended.values())}  # fmt: skip

    def _policy_ask(self, q: zenoh.Query) -> Asked | None:
        try:
            algorithm, task = keys.parse_policy_key(str(q.key_expr))
        except ValueError as exc:
            self.rt.count_drop("learner/policy query", exc)
            reply_error(q, "invalid", str(exc))
            return None
        if q.payload is None or not q.payload.to_bytes():  # an asker without a descriptor (or from before them)
            return Asked(PolicyAsk(algorithm, task), q)
        query = self.rt.decode_query(q, PolicyQuery, "learner/policy query")
        return None if query is None else Asked(PolicyAsk(algorithm, task, query.descriptor), q)

    def _refused_unread(self, sample: zenoh.Sample) -> None:
        """On zenoh's receive thread: note whom to tell it is busy (a set: a flood costs one notice)."""
        with contextlib.suppress(ValueError):  # (a key the subscription matched is a trajectory key)
            self.owed_busy.add(keys.robot_of_trajectory_key(str(sample.key_expr)))

    def _tell_busy(self) -> None:
        """A busy receipt to each robot whose trajectories were refused unread: it keeps them, resends later."""
        while self.owed_busy:
            robot = self.owed_busy.pop()
            self.rt.put(keys.learner_ack(robot), TrajectoryAck(robot=robot, run="", applied_through=0, busy=True))

    def run(self) -> None:
        self.rt.announce()
        while not self.rt.stopping:
            job = self.inbox.next(timeout=0.1)
            if job is not None:
                with self.rt.guard(job_name(job), getattr(job, "query", None)):
                    self._work(job)
            self._tell_busy()

    def _work(self, job: Heard | Asked) -> None:
        match job:
            case Heard(Trajectory() as trajectory):
                self._take(trajectory)
            case Asked(PolicyAsk(algorithm, _), q) if algorithm not in (None, self.core.active_name):
                reply_error(q, "not_found", f"{algorithm} is not the active learner ({self.core.active_name} is)")
            case Asked(PolicyAsk(_, task, descriptor), q):
                params = self.core.policy(task, descriptor)
                reply_ok(q, keys.learner_policy(params.algorithm, params.task_index), params)
            case Asked(LearnerCommand() as command, q):
                self._command(command, q)

    def _publish(self, params_list: list[PolicyParams]) -> None:
        for params in params_list:
            key = keys.learner_policy(params.algorithm, params.task_index)
            self.rt.put(key, params, congestion_control=zenoh.CongestionControl.BLOCK)

    def _take(self, traj: Trajectory) -> None:
        """Take one trajectory (`LearnerCore.take`), publish what changed, send its receipt."""
        taken = self.core.take(traj, self.journal)
        if taken.drop:
            self.rt.count_drop(taken.drop, f"{traj.robot}/{traj.run} seq {traj.seq}: {taken.reason}")
        self._publish(taken.policies)
        self.rt.put(keys.learner_ack(traj.robot), taken.receipt)
        self.receipts += 1
        if taken.new and self.checkpoint_every and self.core.consumed % self.checkpoint_every == 0:
            self.checkpoint()  # keeps the journal, and a restart's replay, short

    def checkpoint(self, path: Path | None = None) -> LearnerStatus | None:
        """Checkpoint to `path` (default: the checkpoint directory; None if there is neither). A checkpoint
        into the checkpoint directory holds everything journaled, so the journal starts again empty."""
        path = path or self.checkpoint_dir
        if path is None:
            return None
        status = self.core.checkpoint(path)
        if self.journal is not None and self.checkpoint_dir is not None and _same(path, self.checkpoint_dir):
            self.journal.checkpointed()
        return status

    def _command(self, cmd: LearnerCommand, q: zenoh.Query) -> None:
        try:
            match cmd.command:
                case "status":
                    status = self.core.status()
                case "swap":
                    assert cmd.algorithm is not None  # the schema requires it for a swap
                    status, params = self.core.swap(cmd.algorithm)
                    self.checkpoint()  # a journal never spans a swap (journal.py)
                    self._publish(params)
                    self.rt.log.info("%s (carried over: %s)", status.message, "; ".join(status.carried_over))
                case "checkpoint":
                    if self.checkpoint_dir is None:
                        return reply_error(q, "refused", "checkpoint needs a --checkpoint-dir (this learner has none)")
                    target = named_checkpoint(self.checkpoint_dir, cmd.path) if cmd.path else None
                    status = self.checkpoint(target)
            reply_ok(q, keys.LEARNER_CONTROL, status)
        except ValueError as exc:  # a checkpoint name that is a path, a planted symlink, a bad swap
            reply_error(q, "invalid", f"{cmd.command} failed: {exc}")
        except OSError as exc:  # the disk refused the checkpoint
            reply_error(q, "internal", f"{cmd.command} failed: {exc}")


def _same(a: Path, b: Path) -> bool:
    return Path(a).resolve() == Path(b).resolve()
