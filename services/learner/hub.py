"""The learner service's core, without a network: which algorithm is active, trajectory bookkeeping,
swaps and checkpoints.

Exactly-once consumption: each agent run numbers its trajectories 0, 1, 2, ... (`Trajectory.seq`, with
`Trajectory.run` naming the run). Per run the hub keeps a watermark (every seq below it applied) and the
applied seqs above it; a trajectory whose seq is among them is dropped and counted as a duplicate, any
other is applied, in whatever order it comes, so a resent trajectory fills its gap (the agent resends
what `receipt` has not covered; docs/reliability.md, "Nothing lost"). Only when a run's applied seqs
above its watermark pass MAX_AHEAD is the gap given up, and its seqs counted as lost. Swaps happen
between two trajectories (the service applies both from one queue), so none is lost or consumed twice
across a swap.
Swapping back to an algorithm used before resumes its own state.

On-policy learners (REINFORCE, eNAC, PG-ELLA: `on_policy = True`) are given only trajectories of the
task's newest published policy: a learned episode whose `policy_version` is older than the task's last
publication was started before the agent received it (a race of a few ms at every batch boundary), and its
score, computed against the new θ, would pull θ back toward the old one. Such a trajectory is counted as
stale and not learned from; off-policy Q-learning takes it.
"""

from __future__ import annotations

import json
from pathlib import Path

from schemas.messages import MAX_ACKED, LearnerStatus, PolicyParams, Trajectory, TrajectoryAck
from services.files import atomic_write
from services.learner import algorithms
from services.learner.algorithms import Learner, carry_over

#: Bounds on what one client can make the learner hold (docs/reliability.md): tasks with state, agent runs
#: with a sequence count, and the length of an episode it learns from (the training step limit is 200; a
#: real-time drive can reach 100,000 steps, which no learner here learns from).
MAX_TASKS = 1024
MAX_STREAMS = 4096
MAX_LEARNED_STEPS = 10_000
#: Steps a learner may hold in batches not yet full, summed over tasks: each task's batch is bounded, but
#: 1,024 tasks times a batch of 10,000-step episodes is not (200,000 is ten steady robots' worth).
MAX_BUFFERED_STEPS = 500_000
#: Applied seqs one run may have above its watermark (trajectories that overtook a missing one) before
#: the missing ones are given up as lost.
MAX_AHEAD = 4096


#: How far a restored learner's policy version jumps past its checkpoint's: it may have published since
#: that checkpoint (one version per changed task, at most one per trajectory, 1,024 at a swap), and the
#: agents keep only policies newer than the one they hold, so a restored learner must never reuse a number.
RESTORE_VERSION_GAP = 2**24


class Refused(ValueError):
    """A trajectory the learner will not hold (over a bound); counted and dropped by the service."""


#: hub.json's fields and their types; a checkpoint missing one fails to load, naming it.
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


class LearnerHub:
    def __init__(self, active: str = "pg-ella", factories: dict | None = None):
        self.factories = factories or {}
        self.instances: dict[str, Learner] = {}
        self.active_name = ""
        self._activate(active)
        self.version = 0
        self.consumed = 0
        self.per_robot: dict[str, int] = {}
        self.next_seq: dict[str, int] = {}  # per run: the watermark, every seq below it applied
        self.ahead: dict[str, set[int]] = {}  # per run: applied seqs above its watermark
        self.duplicates = 0
        self.lost = 0
        self.tasks_seen: set[int] = set()
        self.carried: tuple[str, ...] = ()
        self.published: dict[int, int] = {}  # task -> version of its last publication
        self.stale = 0

    # ------------------------------------------------------------------------------- algorithms

    def _activate(self, name: str) -> Learner:
        if name not in self.instances:
            self.instances[name] = algorithms.make(name, **self.factories.get(name, {}))
        self.active_name = name
        return self.instances[name]

    @property
    def active(self) -> Learner:
        return self.instances[self.active_name]

    def policy(self, task: int) -> PolicyParams:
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

    def consume(self, traj: Trajectory) -> list[PolicyParams]:
        """Feed one trajectory to the active algorithm; returns the policies to publish."""
        stream = f"{traj.robot}/{traj.run}"
        if stream not in self.next_seq and len(self.next_seq) >= MAX_STREAMS:
            raise Refused(f"a new agent run {stream} beyond the bound of {MAX_STREAMS} runs")
        if traj.task_index not in self.tasks_seen and len(self.tasks_seen) >= MAX_TASKS:
            raise Refused(f"a new task {traj.task_index} beyond the bound of {MAX_TASKS} tasks")
        if self.applied(traj):
            self.duplicates += 1
            return []
        self._mark_applied(stream, traj.seq)
        if len(traj.rewards) > MAX_LEARNED_STEPS:  # taken (so not resent, not lost) but not learned from
            raise Refused(f"an episode of {len(traj.rewards)} steps, over the {MAX_LEARNED_STEPS} learned from")
        held = getattr(self.active, "buffered_steps", lambda: 0)()  # user episodes are cloned, not held
        if traj.policy_source != "user" and held + len(traj.rewards) > MAX_BUFFERED_STEPS:
            raise Refused(f"{held} steps already wait in unfinished batches, the bound is {MAX_BUFFERED_STEPS}")
        self.consumed += 1
        self.per_robot[traj.robot] = self.per_robot.get(traj.robot, 0) + 1
        self.tasks_seen.add(traj.task_index)
        if self.is_stale(traj):
            self.stale += 1
            return []
        return self._publishable(self.active.consume(traj))

    def applied(self, traj: Trajectory) -> bool:
        """True if this run's trajectory of this seq was taken already."""
        stream = f"{traj.robot}/{traj.run}"
        return traj.seq < self.next_seq.get(stream, 0) or traj.seq in self.ahead.get(stream, ())

    def _mark_applied(self, stream: str, seq: int) -> None:
        mark, ahead = self.next_seq.get(stream, 0), self.ahead.setdefault(stream, set())
        ahead.add(seq)
        if len(ahead) > MAX_AHEAD:  # give the oldest gap up: its seqs will never be learned from
            lowest = min(ahead)
            self.lost += lowest - mark
            mark = lowest
        while mark in ahead:
            ahead.discard(mark)
            mark += 1
        self.next_seq[stream] = mark
        if not ahead:
            del self.ahead[stream]

    def missing(self) -> int:
        """Seqs below some applied one that have not come yet (a resend should bring them)."""
        return sum(max(a) + 1 - self.next_seq[s] - len(a) for s, a in self.ahead.items())

    def receipt(self, traj: Trajectory, refused: bool = False) -> TrajectoryAck:
        """What the agent run of `traj` may forget: every seq below the watermark, those applied above it,
        and `traj`'s own if it was refused for good (a resend would be refused again)."""
        stream = f"{traj.robot}/{traj.run}"
        seqs = {traj.seq} if refused else set()
        seqs |= set(sorted(self.ahead.get(stream, ()))[: MAX_ACKED - len(seqs)])
        mark = self.next_seq.get(stream, 0)
        return TrajectoryAck(robot=traj.robot, run=traj.run, applied_through=mark, seqs=tuple(sorted(seqs)))

    # -------------------------------------------------------------------------------- commands

    def swap(self, name: str) -> tuple[LearnerStatus, list[PolicyParams]]:
        """Make `name` active; returns the status and every known task's policy under it."""
        old = self.active
        if name == old.name:
            return self.status(f"{name} is already active"), []
        resumed = name in self.instances
        new = self._activate(name)
        carried = ["trajectory counts and sequence numbers", f"tasks seen {sorted(self.tasks_seen)}"]
        if resumed:
            carried.append(f"{name}'s own state from before")
        carried += carry_over(old, new)
        self.carried = tuple(carried)
        tasks = sorted(set(new.known_tasks()) | self.tasks_seen)
        return self.status(f"swapped {old.name} -> {name}"), self._publishable(tasks)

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
            "next_seq": self.next_seq,
            "ahead": {stream: sorted(seqs) for stream, seqs in self.ahead.items()},
            "duplicates": self.duplicates,
            "lost": self.lost,
            "tasks_seen": sorted(self.tasks_seen),
            "published": {str(t): v for t, v in self.published.items()},
            "stale": self.stale,
        }
        atomic_write(root / "hub.json", json.dumps(meta, indent=2).encode())
        return self.status(f"checkpoint written to {root}", str(root))

    @classmethod
    def restore(cls, path: str | Path, factories: dict | None = None) -> LearnerHub:
        """The hub a checkpoint directory holds; algorithms it lacks are made from `factories` on a swap."""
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
        hub = cls(meta["active"], factories)
        hub.instances = {p.stem: algorithms.load(p) for p in sorted(root.glob("*.npz"))}
        hub.active_name = meta["active"]
        if hub.active_name not in hub.instances:
            raise ValueError(f"{root}: checkpoint of the active algorithm {hub.active_name} is missing")
        hub.version, hub.consumed, hub.per_robot = meta["version"], meta["consumed"], meta["per_robot"]
        hub.version += RESTORE_VERSION_GAP  # versions never go back (see RESTORE_VERSION_GAP)
        hub.next_seq, hub.duplicates, hub.lost = meta["next_seq"], meta["duplicates"], meta["lost"]
        hub.tasks_seen = set(meta["tasks_seen"])
        hub.ahead = {stream: set(seqs) for stream, seqs in meta.get("ahead", {}).items() if seqs}
        hub.published = {int(t): int(v) for t, v in meta.get("published", {}).items()}
        hub.stale = int(meta.get("stale", 0))
        return hub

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
        )
