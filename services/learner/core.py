"""The learner service's core, without a network: which algorithm is active, taking a trajectory exactly
once (`take`), swaps and checkpoints.

Taking a trajectory (`take`, docs/reliability.md, "Nothing lost"): the ledger (`exactly_once.py`) says
whether its (run, seq) was applied; a new one is fed to the active algorithm, journaled (on disk before
its receipt goes out, when the learner has a checkpoint directory), and answered with a receipt. A
duplicate is counted and answered with a receipt too. Swaps happen between two trajectories (the service
applies both from one queue), so none is lost or consumed twice across a swap. Swapping back to an
algorithm used before resumes its own state.

On-policy learners (REINFORCE, eNAC, PG-ELLA: `on_policy = True`) are given only trajectories of the
task's newest published policy: a learned episode whose `policy_version` is older than the task's last
publication was started before the agent received it (a race of a few ms at every batch boundary), and its
score, computed against the new θ, would pull θ back toward the old one. Such a trajectory is counted as
stale and not learned from; off-policy Q-learning takes it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from schemas.errors import SarlError
from schemas.messages import MAX_EPISODE_STEPS, LearnerStatus, PolicyParams, Trajectory, TrajectoryAck
from services.atomic_files import atomic_write
from services.learner import algorithms
from services.learner.algorithms import Learner, carry_over
from services.learner.exactly_once import SeqLedger, stream_of
from services.learner.journal import Journal
from services.learner.verdicts import Verdicts

#: Bounds on what one client can make the learner hold (docs/reliability.md): tasks with state and agent runs
#: with a sequence count. The length of an episode it learns from is the core's `max_steps` (`sarl learner
#: --max-steps`), by default the longest an environment can run (MAX_EPISODE_STEPS).
MAX_TASKS = 1024
MAX_STREAMS = 4096
#: Steps a learner may hold in batches not yet full, summed over tasks: each task's batch is bounded, but
#: 1,024 tasks times a batch of long episodes is not. 200,000 is ten steady robots' worth (a batch of ten
#: 200-step episodes on each of ten tasks) and two of the longest episodes; about 14 MB.
MAX_BUFFERED_STEPS = 200_000

#: How far a restored learner's policy version jumps past its checkpoint's: it may have published since
#: that checkpoint (one version per changed task, at most one per trajectory, 1,024 at a swap), and the
#: agents keep only policies newer than the one they hold, so a restored learner must never reuse a number.
RESTORE_VERSION_GAP = 2**24


class TrajectoryRefused(SarlError, ValueError):
    """A trajectory the learner will not hold (over a bound); counted and dropped by the service."""


#: What a trajectory's consumption may raise and the learner survives (the service counts it a drop).
LEARNING_ERRORS = (TrajectoryRefused, ValueError, ArithmeticError, np.linalg.LinAlgError)


@dataclass
class Taken:
    """What taking one trajectory did: whether it was new, the policies to publish, the receipt to send,
    and why it was not learned from (`drop` names the counter, `reason` says why), if it was not."""

    new: bool
    receipt: TrajectoryAck
    policies: list[PolicyParams] = field(default_factory=list)
    drop: str = ""
    reason: str = ""


#: hub.json's fields and their types (the file keeps the name it has had since the first checkpoints); a
#: checkpoint missing one fails to load, naming it.
_HUB_FIELDS = {
    "active": str,
    "version": int,
    "consumed": int,
    "per_robot": dict,
    "next_seq": dict,
    "duplicates": int,
    "lost": int,
    "tasks_seen": list,
}


class LearnerCore:
    def __init__(self, active: str = "pg-ella", factories: dict | None = None, max_steps: int = MAX_EPISODE_STEPS):
        if max_steps < 1:
            raise ValueError(f"max_steps must be at least 1, got {max_steps}")
        self.factories, self.max_steps = factories or {}, max_steps
        self.instances: dict[str, Learner] = {}
        self.active_name = ""
        self._activate(active)
        self.version = 0
        self.consumed = 0
        self.per_robot: dict[str, int] = {}
        self.ledger = SeqLedger()
        self.duplicates = 0
        self.tasks_seen: set[int] = set()
        self.carried: tuple[str, ...] = ()
        self.published: dict[int, int] = {}  # task -> version of its last publication
        self.stale = 0
        self.verdicts = Verdicts()  # train to criterion over the wire (verdicts.py)

    # ------------------------------------------------------------------------------- algorithms

    def _activate(self, name: str) -> Learner:
        if name not in self.instances:
            self.instances[name] = algorithms.make(name, **self.factories.get(name, {}))
        self.active_name = name
        return self.instances[name]

    @property
    def active(self) -> Learner:
        return self.instances[self.active_name]

    def policy(self, task: int, descriptor: tuple[float, ...] = ()) -> PolicyParams:
        """The task's policy now; for a task the active learner never met, from its descriptor when the
        learner can start one from it (`zero_shot_params`: the lifelong learners, docs/lifelong.md)."""
        zero_shot = getattr(self.active, "zero_shot_params", None)
        if descriptor and zero_shot is not None:
            return zero_shot(task, self.version, descriptor)
        return self.active.policy_params(task, self.version)

    def _publishable(self, tasks: list[int]) -> list[PolicyParams]:
        out = []
        for task in tasks:
            self.version += 1
            self.published[task] = self.version
            out.append(self.active.policy_params(task, self.version))
        return out

    def is_stale(self, traj: Trajectory) -> bool:
        """A learned episode of an on-policy learner that acted with an older policy than the newest."""
        return (
            getattr(self.active, "on_policy", False)
            and traj.policy_source == "learned"
            and traj.policy_version < self.published.get(traj.task_index, -1)
        )

    # --------------------------------------------------------------------------- trajectories

    def take(self, traj: Trajectory, journal: Journal | None = None) -> Taken:
        """The learner's exactly-once step: consume, journal it if new (on disk before the receipt, so an
        acknowledged trajectory survives a crash), and make its receipt. A refused or unlearnable
        trajectory is taken all the same, and its receipt says so."""
        new, policies, drop, reason = not self.applied(traj), [], "", ""
        try:
            policies = self.consume(traj)
        except TrajectoryRefused as exc:
            drop, reason = "refused trajectory", str(exc)
        except LEARNING_ERRORS as exc:  # a bad batch must not kill the run
            drop, reason = "unlearnable trajectory", str(exc)
        if new and journal is not None:
            journal.record(traj)
        receipt = self.ledger.receipt(traj, refused=drop == "refused trajectory")
        return Taken(new, receipt, policies, drop, reason)

    def consume(self, traj: Trajectory) -> list[PolicyParams]:
        """Feed one trajectory to the active algorithm unless it was applied already; returns the policies
        to publish. Raises TrajectoryRefused over a bound (the trajectory is then taken, never learned)."""
        stream = stream_of(traj)
        if not self.ledger.knows(stream) and self.ledger.streams >= MAX_STREAMS:
            raise TrajectoryRefused(f"a new agent run {stream} beyond the bound of {MAX_STREAMS} runs")
        if traj.task_index not in self.tasks_seen and len(self.tasks_seen) >= MAX_TASKS:
            raise TrajectoryRefused(f"a new task {traj.task_index} beyond the bound of {MAX_TASKS} tasks")
        if self.applied(traj):
            self.duplicates += 1
            return []
        self.ledger.mark(traj)
        steps = len(traj.rewards)
        if steps > self.max_steps:  # taken (so not resent, not lost) but not learned from
            raise TrajectoryRefused(f"an episode of {steps} steps, over the learner's limit of {self.max_steps} "
                                    "(sarl learner --max-steps)")  # fmt: skip
        if traj.check is not None:  # judged by, never learned from
            return self._publishable(self.verdicts.take(traj, self.active))
        held = getattr(self.active, "buffered_steps", lambda: 0)()  # user episodes are cloned, not held
        if traj.policy_source != "user" and held + steps > MAX_BUFFERED_STEPS:
            bound = MAX_BUFFERED_STEPS
            raise TrajectoryRefused(f"{held} steps already wait in unfinished batches, the bound is {bound}")
        self.consumed += 1
        self.per_robot[traj.robot] = self.per_robot.get(traj.robot, 0) + 1
        self.tasks_seen.add(traj.task_index)
        ended = self.verdicts.before(traj, self.active) if self.verdicts.judged else []
        if self.is_stale(traj):
            self.stale += 1
            return self._publishable(ended)
        changed = self.active.consume(traj)
        return self._publishable([*ended, *(t for t in changed if t not in ended)])

    def applied(self, traj: Trajectory) -> bool:
        """True if this run's trajectory of this seq was taken already."""
        return self.ledger.applied(traj)

    def missing(self) -> int:
        """Seqs below some applied one that have not come yet (a resend should bring them)."""
        return self.ledger.missing()

    def receipt(self, traj: Trajectory, refused: bool = False) -> TrajectoryAck:
        return self.ledger.receipt(traj, refused)

    @property
    def lost(self) -> int:
        return self.ledger.lost

    # -------------------------------------------------------------------------------- commands

    def swap(self, name: str) -> tuple[LearnerStatus, list[PolicyParams]]:
        """Make `name` active; returns the status and every known task's policy under it."""
        old = self.active
        if name == old.name:
            return self.status(f"{name} is already active"), []
        resumed = name in self.instances
        if resumed:
            self._check_basis(name)
        new = self._activate(name)
        carried = ["trajectory counts and sequence numbers", f"tasks seen {sorted(self.tasks_seen)}"]
        if resumed:
            carried.append(f"{name}'s own state from before")
        carried += carry_over(old, new)
        self.carried = tuple(carried)
        tasks = sorted(set(new.known_tasks()) | self.tasks_seen)
        return self.status(f"swapped {old.name} -> {name}"), self._publishable(tasks)

    def _check_basis(self, name: str) -> None:
        """ValueError, naming both sizes, when the state `name` holds from before (a checkpoint's) has
        another basis size (d × k) than its configuration now asks for: resuming it would run another model."""
        held = getattr(self.instances[name], "basis_shape", None)
        if held is None or name not in self.factories:
            return
        asked = algorithms.make(name, **self.factories[name]).basis_shape
        if asked != held:
            raise ValueError(f"a swap to {name} is refused: its state from before has a basis of d x k = "
                             f"{held[0]} x {held[1]}, its configuration asks for {asked[0]} x {asked[1]}")  # fmt: skip

    def checkpoint(self, path: str | Path) -> LearnerStatus:
        """Save every algorithm's state and the bookkeeping under `path` (a directory)."""
        root = Path(path)
        root.mkdir(parents=True, exist_ok=True)
        for name, learner in self.instances.items():
            algorithms.save(learner, root / f"{name}.npz")
        meta = {
            "active": self.active_name,
            "version": self.version,
            "consumed": self.consumed,
            "per_robot": self.per_robot,
            **self.ledger.state(),
            "duplicates": self.duplicates,
            "tasks_seen": sorted(self.tasks_seen),
            "published": {str(t): v for t, v in self.published.items()},
            "stale": self.stale,
            "verdicts": self.verdicts.state(),
        }
        atomic_write(root / "hub.json", json.dumps(meta, indent=2).encode())
        return self.status(f"checkpoint written to {root}", str(root))

    @classmethod
    def restore(cls, path: str | Path, factories: dict | None = None, jump: bool = True,
                max_steps: int = MAX_EPISODE_STEPS) -> LearnerCore:  # fmt: skip
        """The core a checkpoint directory holds; algorithms it lacks are made from `factories` on a swap."""
        root = Path(path)
        try:
            meta = json.loads((root / "hub.json").read_text())
        except (OSError, ValueError) as exc:
            raise ValueError(f"{root}: no readable hub.json ({exc})") from exc
        if not isinstance(meta, dict):
            raise ValueError(f"{root}/hub.json: expected a JSON object")
        for name, kind in _HUB_FIELDS.items():
            if not isinstance(meta.get(name), kind):
                raise ValueError(f"{root}/hub.json: field {name!r} is missing or not a {kind.__name__}")
        core = cls(meta["active"], factories, max_steps)
        core.instances = {p.stem: algorithms.load(p) for p in sorted(root.glob("*.npz"))}
        core.active_name = meta["active"]
        if core.active_name not in core.instances:
            raise ValueError(f"{root}: checkpoint of the active algorithm {core.active_name} is missing")
        core.version, core.consumed, core.per_robot = meta["version"], meta["consumed"], meta["per_robot"]
        if jump:
            core.jump_versions()
        core.ledger, core.duplicates = SeqLedger.from_state(meta), meta["duplicates"]
        core.tasks_seen = set(meta["tasks_seen"])
        core.published = {int(t): int(v) for t, v in meta.get("published", {}).items()}
        core.stale = int(meta.get("stale", 0))
        if "verdicts" in meta:  # a checkpoint from before train to criterion over the wire has none
            try:
                core.verdicts = Verdicts.from_state(meta["verdicts"])
            except ValueError as exc:
                raise ValueError(f"{root}/hub.json: field 'verdicts': {exc}") from exc
        return core

    def jump_versions(self) -> None:
        """Move the policy version past anything the previous process may have published since its
        checkpoint (RESTORE_VERSION_GAP). After the journal's replay, not before: replayed, the journal's
        trajectories meet the versions they were made under, as they did the first time; a jump before
        would make every one after the replay's first update stale, and the state differ."""
        self.version += RESTORE_VERSION_GAP

    def status(self, message: str = "", checkpoint_path: str | None = None) -> LearnerStatus:
        extra = (
            f"duplicates dropped {self.duplicates}, lost {self.lost}, awaiting resend {self.missing()}, "
            f"stale {self.stale}"
        )
        return LearnerStatus(
            ok=True,
            active=self.active_name,
            trajectories_consumed=self.consumed,  # type: ignore[arg-type]
            consumed_per_robot=dict(self.per_robot),
            tasks_seen=tuple(sorted(self.tasks_seen)),
            policy_version=self.version,
            carried_over=self.carried,
            checkpoint_path=checkpoint_path,
            message=f"{message}; {extra}" if message else extra,
            duplicates=self.duplicates,
            lost=self.lost,
            awaiting_resend=self.missing(),
            stale=self.stale,
        )
