"""The learner service: consumes trajectories, fits the active algorithm, publishes policies.

Its keys are `learner` in schemas/topology.toml. Trajectories, policy queries and control commands go
through one queue, worked by the main thread, so a swap falls between two trajectories: none is lost or
applied twice. The rules (exactly-once, swap, checkpoint) are in `core.py`; this shell decodes and encodes.
"""

from __future__ import annotations

import argparse
import queue
from dataclasses import dataclass
from pathlib import Path

import zenoh

from schemas import keys
from schemas.messages import ALGORITHM_NAMES, LearnerCommand, LearnerStatus, PolicyParams, Trajectory
from services.learner.core import LearnerCore
from services.learner.journal import Journal
from services.learner.persistence import named_checkpoint
from services.learner.settings import learner_factories
from services.queries import reply_error, reply_ok
from services.runtime import ServiceRuntime, run_command, setup_logging
from services.session import SessionConfig

SERVICE = "learner"


@dataclass(frozen=True)
class Learn:
    trajectory: Trajectory


@dataclass(frozen=True)
class AnswerPolicy:
    algorithm: str | None  # None: whichever is active
    task: int
    query: zenoh.Query


@dataclass(frozen=True)
class Control:
    command: LearnerCommand
    query: zenoh.Query


class LearnerService:
    def __init__(
        self,
        rt: ServiceRuntime,
        core: LearnerCore,
        checkpoint_dir: Path | None = None,
        checkpoint_every: int = 100,
        journal: Journal | None = None,
    ):
        self.rt, self.core, self.checkpoint_dir, self.journal = rt, core, checkpoint_dir, journal
        self.checkpoint_every = checkpoint_every
        self.receipts = 0  # TrajectoryAcks sent
        self.jobs: queue.Queue[Learn | AnswerPolicy | Control] = queue.Queue()
        rt.subscribe(keys.AGENT_TRAJECTORY_ALL, self._on_trajectory)
        rt.queryable(keys.LEARNER_CONTROL, self._on_control)
        rt.queryable(keys.LEARNER_POLICY_ALL, self._on_policy_query)
        rt.figures = lambda: {
            "consumed": core.consumed,
            "duplicates": core.duplicates,
            "lost": core.lost,
            "awaiting_resend": core.missing(),
            "receipts_sent": self.receipts,
            "stale": core.stale,
            "policy_version": core.version,
        }

    # ------------------------------------------------------------------ callbacks: decode, enqueue

    def _on_trajectory(self, sample) -> None:
        traj = self.rt.decode_or_drop(Trajectory, sample.payload, "agent/trajectory")
        if traj is not None:
            self.jobs.put(Learn(traj))

    def _on_control(self, q) -> None:
        cmd = self.rt.decode_query(q, LearnerCommand, "learner/control")
        if cmd is not None:
            self.jobs.put(Control(cmd, q))

    def _on_policy_query(self, q) -> None:
        try:
            algorithm, task = keys.parse_policy_key(str(q.key_expr))
        except ValueError as exc:
            self.rt.count_drop("learner/policy query", exc)
            return reply_error(q, "invalid", str(exc))
        self.jobs.put(AnswerPolicy(algorithm, task, q))

    # ------------------------------------------------------------------------- work (main thread)

    def run(self) -> None:
        self.rt.announce()
        while not self.rt.stopping:
            try:
                job = self.jobs.get(timeout=0.1)
            except queue.Empty:
                continue
            with self.rt.guard(type(job).__name__, getattr(job, "query", None)):
                self._work(job)

    def _work(self, job: Learn | AnswerPolicy | Control) -> None:
        match job:
            case Learn(trajectory):
                self._consume(trajectory)
            case AnswerPolicy(algorithm, task, q):
                if algorithm not in (None, self.core.active_name):
                    reply_error(q, "not_found", f"{algorithm} is not the active learner ({self.core.active_name} is)")
                else:
                    params = self.core.policy(task)
                    reply_ok(q, keys.learner_policy(params.algorithm, params.task_index), params)
            case Control(command, q):
                self._command(command, q)

    def _publish(self, params_list: list[PolicyParams]) -> None:
        for params in params_list:
            key = keys.learner_policy(params.algorithm, params.task_index)
            self.rt.put(key, params, congestion_control=zenoh.CongestionControl.BLOCK)

    def _consume(self, traj: Trajectory) -> None:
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

    def _command(self, cmd: LearnerCommand, q) -> None:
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

    def final_checkpoint(self) -> None:
        self.checkpoint()


def _same(a: Path, b: Path) -> bool:
    return Path(a).resolve() == Path(b).resolve()


def open_learner(args: argparse.Namespace, factories: dict) -> tuple[LearnerCore, Journal | None, str]:
    """The core to start from (a checkpoint, or new) with the checkpoint directory's journal replayed into
    it, the journal, and a line saying what was resumed. SystemExit on a journal that cannot be used."""
    resume = args.restore or (
        args.checkpoint_dir if args.checkpoint_dir and (args.checkpoint_dir / "hub.json").exists() else None
    )
    core = LearnerCore.restore(resume, factories) if resume else LearnerCore(args.algorithm, factories)
    said = f"resumed from {resume}" if resume else ""
    if args.checkpoint_dir is None:
        return core, None, said
    journal = Journal(args.checkpoint_dir)
    if journal.log.torn:
        said += f"; cut a torn last record of {journal.log.torn} bytes off the journal"
    if journal.pending and args.restore and not _same(args.restore, args.checkpoint_dir):
        raise SystemExit(
            f"{journal.log.path} holds {journal.pending} trajectories taken after the checkpoint in "
            f"{args.checkpoint_dir}, not after {args.restore}: restore from {args.checkpoint_dir}, or move the "
            "journal away"
        )
    try:
        replayed = journal.replay(core.take)
    except ValueError as exc:
        raise SystemExit(str(exc)) from exc
    if replayed:
        said += f"; replayed {replayed} journaled trajectories"
    return core, journal, said.lstrip("; ")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="sarl learner",
        description="fit the active algorithm, publish policies",
        epilog="A running learner is controlled with `sarl learner status`, `sarl learner checkpoint [--name N]` "
        "and `sarl learner swap ALGORITHM` (each takes --connect and --timeout).",
    )
    parser.add_argument("--algorithm", choices=ALGORITHM_NAMES, default="pg-ella")
    parser.add_argument("--connect", help="zenoh endpoint(s), comma-separated")
    parser.add_argument(
        "--checkpoint-dir",
        type=Path,
        help="checkpoint directory: resumed from if it holds one, written every --checkpoint-every "
        "trajectories and on exit; every trajectory taken in between is journaled there (journal.py)",
    )
    parser.add_argument("--checkpoint-every", type=int, default=100, help="trajectories between checkpoints")
    parser.add_argument("--restore", type=Path, help="start from a checkpoint directory")
    parser.add_argument(
        "--config", type=Path, help="TOML file of hyper-parameters, a table per algorithm (learner/settings.py)"
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="ALGORITHM.KEY=VALUE",
        help="override one hyper-parameter, e.g. enac.epsilon=0.2 or pg-ella.base=reinforce (repeatable)",
    )
    args = parser.parse_args(argv)
    setup_logging()
    try:
        factories = learner_factories(args.config, tuple(args.set))
    except ValueError as exc:
        parser.error(str(exc))
    core, journal, resumed = open_learner(args, factories)
    session = SessionConfig.from_env(connect=tuple(args.connect.split(",")) if args.connect else None)
    with ServiceRuntime(SERVICE, "0", session) as rt:
        if resumed:
            rt.log.info("%s: %s", resumed, core.status().message)
        service = LearnerService(rt, core, args.checkpoint_dir, args.checkpoint_every, journal)
        try:
            service.run()
        finally:
            service.final_checkpoint()
    return 0


if __name__ == "__main__":
    raise SystemExit(run_command(main, "sarl learner"))
