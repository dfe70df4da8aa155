"""The learner's side of train to criterion over the wire, without a network (docs/lifelong.md, "Over the
services"): the agent sends its check episodes, θ_u's on the same starts and the fold rollouts as
trajectories tagged with a `CheckTag`; this module judges each task from them exactly as the agent does
(`services/agent/runner.py`, `_check`) and tells the learner what the in-process chains tell it
(`sarl/experiments/chains.py`):

- a check round that does not solve the task: `observe_check(task, success, user_success)` (LPG-FTW's
  fallback), where the learner has it;
- the round that ends the task (solved, or unsolved at the cap): `end_task(task, solved)`, or, for a
  learner that folds from fresh rollouts (`fold_rollouts`), `end_task(task, solved, rollouts)` once the
  fold round has come. A learner without `end_task` (a single-task one) only has its checks counted.

The episodes of a round may arrive in any order (a resend after a loss); a round is judged when its last
one arrives. If the learner waits for fold rollouts that the agent's stage does not send, a training
episode of another task ends the wait: the task is folded from its last session, and the log says so.
Everything held is state (`state`, `from_state`), so a checkpoint between two episodes of a round loses
nothing.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

from schemas.codec import decode, encode
from schemas.messages import CheckTag, Trajectory
from services.criterion import solves

log = logging.getLogger("sarl.learner")


def _wants_rollouts(learner) -> int:
    return int(getattr(getattr(learner, "config", None), "fold_rollouts", 0) or 0)


@dataclass
class Verdicts:
    """Rounds in progress and tasks judged but not yet folded (module docstring)."""

    #: (task, kind, trained) -> {index: success} of a check or θ_u round still short of episodes
    rounds: dict[tuple[int, str, int], dict[int, bool]] = field(default_factory=dict)
    #: task -> θ_u's success rate on the check starts
    user: dict[int, float] = field(default_factory=dict)
    #: task -> whether it met its criterion, for a task judged and waiting for its fold rollouts
    judged: dict[int, bool] = field(default_factory=dict)
    #: task -> {index: rollout} of a fold round still short of episodes
    folds: dict[int, dict[int, Trajectory]] = field(default_factory=dict)
    #: task -> the verdict, for every task ended so far
    ended: dict[int, bool] = field(default_factory=dict)
    checks: int = 0  # check episodes taken

    def take(self, traj: Trajectory, learner) -> list[int]:
        """One tagged episode; returns the tasks whose policy changed (to publish)."""
        tag, task = traj.check, traj.task_index
        assert tag is not None, "a training episode goes to `before`, not to `take`"
        self.checks += 1
        if tag.kind == "fold":
            self.folds.setdefault(task, {})[tag.index] = traj
            return self._fold_if_ready(task, learner)
        held = self.rounds.setdefault((task, tag.kind, tag.trained), {})
        held[tag.index] = bool(traj.success)
        if len(held) < tag.round:
            return []
        successes = sum(self.rounds.pop((task, tag.kind, tag.trained)).values())
        if tag.kind == "user":
            self.user[task] = successes / tag.round
            return []
        return self._judge(task, tag, successes, learner)

    def before(self, traj: Trajectory, learner) -> list[int]:
        """Before a training episode: a task still waiting for fold rollouts that never came is folded from
        its last session once an episode of another task arrives. Returns the tasks whose policy changed."""
        changed: list[int] = []
        for task in [t for t in self.judged if t != traj.task_index]:
            why = "(does the agent's stage send fold_rollouts?); folding it from its last session"
            log.warning("task %d: no fold rollouts before task %d's episodes %s", task, traj.task_index, why)
            changed += self._end(task, self.judged.pop(task), None, learner)
            self.folds.pop(task, None)
        return changed

    def _judge(self, task: int, tag: CheckTag, successes: int, learner) -> list[int]:
        solved = solves(successes, tag.round, tag.criterion)
        observe = getattr(learner, "observe_check", None)
        changed = []
        if not solved and observe is not None:  # every unsolved check, the last one at the cap too (the chains')
            changed = list(observe(task, successes / tag.round, self.user.get(task)))
        if not solved and tag.trained < tag.cap:
            return changed
        if _wants_rollouts(learner) and hasattr(learner, "end_task"):
            self.judged[task] = solved
            return self._fold_if_ready(task, learner)
        return self._end(task, solved, None, learner)

    def _fold_if_ready(self, task: int, learner) -> list[int]:
        held = self.folds.get(task, {})
        if task not in self.judged or not held or len(held) < next(iter(held.values())).check.round:  # type: ignore[union-attr]
            return []
        rollouts = [held[i] for i in sorted(held)]
        self.folds.pop(task)
        return self._end(task, self.judged.pop(task), rollouts, learner)

    def _end(self, task: int, solved: bool, rollouts: list[Trajectory] | None, learner) -> list[int]:
        self.ended[task] = solved
        end = getattr(learner, "end_task", None)
        if end is None:
            return []
        return list(end(task, solved, rollouts) if rollouts is not None else end(task, solved))

    # ------------------------------------------------------------------------------------------ state

    def state(self) -> dict:
        """A JSON-able copy (fold rollouts as msgpack bytes in hex)."""
        return {
            "rounds": [[t, k, n, {str(i): s for i, s in held.items()}] for (t, k, n), held in self.rounds.items()],
            "user": {str(t): r for t, r in self.user.items()},
            "judged": {str(t): s for t, s in self.judged.items()},
            "folds": {str(t): {str(i): encode(tr).hex() for i, tr in held.items()} for t, held in self.folds.items()},
            "ended": {str(t): s for t, s in self.ended.items()},
            "checks": self.checks,
        }

    @classmethod
    def from_state(cls, state: dict) -> Verdicts:
        """The inverse of `state`; ValueError naming the part that does not read."""
        try:
            rounds = {(int(t), str(k), int(n)): _indexed(held, bool) for t, k, n, held in state["rounds"]}
            folds = {int(t): _indexed(held, lambda h: decode(Trajectory, bytes.fromhex(h)))
                     for t, held in state["folds"].items()}  # fmt: skip
            user, judged, ended = (_indexed(state[name], kind) for name, kind in
                                   (("user", float), ("judged", bool), ("ended", bool)))  # fmt: skip
            return cls(rounds, user, judged, folds, ended, int(state["checks"]))
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise ValueError(f"the verdicts' state does not read ({type(exc).__name__}: {exc})") from exc


def _indexed(held: dict, read) -> dict:
    return {int(i): read(v) for i, v in held.items()}
