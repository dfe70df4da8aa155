"""Train to criterion over the wire (services/learner/verdicts.py, through `LearnerCore`): the learner
judges a task from the agent's tagged check episodes as the agent does, in any order of arrival, folds a
solved task into LPG-FTW's basis and keeps an unsolved one out of it, folds from the fold rollouts when it
takes them, and holds a round across a checkpoint. Check episodes are never learned from."""

from __future__ import annotations

import logging

import numpy as np

from schemas.messages import CheckTag
from services.features import RICH
from services.learner.core import LearnerCore
from services.learner.gaussian_pg import PGConfig
from services.learner.lpg_ftw_basis import LPGFTWConfig
from services.policies import from_params
from tests.helpers import exploring_episode

CAP = 50


def _core(**options) -> LearnerCore:
    pg = PGConfig(features=RICH.name, mirror=False, initial="zero", cma_sigma=0.5)
    config = LPGFTWConfig(k=2, base="cma-es", pg=pg, zero_shot=False, fold="solved", **options)
    return LearnerCore("lpg-ftw", {"lpg-ftw": {"config": config}})


class _Run:
    """One agent run's trajectories, numbered in its one sequence as the agent numbers them."""

    def __init__(self, core: LearnerCore):
        self.core, self.seq, self.rng = core, 0, np.random.default_rng(3)

    def _next(self, traj):
        traj = traj.model_copy(update={"seq": self.seq, "run": "r"})
        self.seq += 1
        return traj

    def train(self, task: int, n: int) -> None:
        for _ in range(n):
            run, z = from_params(self.core.policy(task)).draw(self.rng)
            ret = -float(np.sum((run.theta - task) ** 2))
            self.core.take(self._next(exploring_episode(task, z, ret)))

    def tagged(self, task: int, kind: str, trained: int, successes: list[bool], order=None, solved=False):
        """A round of tagged episodes, delivered in `order` (default: as numbered)."""
        made = []
        for i, success in enumerate(successes):
            tag = CheckTag(kind=kind, trained=trained, round=len(successes), index=i, criterion=0.9, cap=CAP,
                           solved=solved)  # fmt: skip
            made.append(self._next(exploring_episode(task, None, 0.0)).model_copy(update={"success": success,
                                                                                       "check": tag}))  # fmt: skip
        return [made[i] for i in (order or range(len(made)))]


def test_a_solved_task_enters_the_basis_an_unsolved_one_keeps_its_theta_and_checks_are_not_learned_from():
    core = _core()
    learner, run = core.active, _Run(core)
    run.train(1, 12)
    consumed, policy = core.consumed, learner.theta(1).copy()
    # a round of 10 arriving out of order; one short of it judges nothing
    late, *rest = run.tagged(1, "check", 12, [True] * 10, order=[9, *range(9)])
    for traj in rest:
        core.take(traj)
    assert 1 in learner.pending and core.verdicts.ended == {}
    assert core.consumed == consumed and np.array_equal(learner.theta(1), policy)  # never learned from
    core.take(late)
    assert core.verdicts.ended == {1: True} and 1 not in learner.pending and learner.column.get(1) == 0
    # task 2: a round short of the criterion below the cap is a check the learner hears; at the cap, its end
    run.train(2, 12)
    for traj in run.tagged(2, "check", 12, [True] * 5 + [False] * 5):
        core.take(traj)
    assert learner.checks[2] == [0.5] and 2 not in core.verdicts.ended
    for traj in run.tagged(2, "check", CAP, [True] * 8 + [False] * 2):  # 80% < 90% at the cap: unsolved
        core.take(traj)
    assert core.verdicts.ended == {1: True, 2: False} and learner.kept == {2} and 2 not in learner.codes
    assert core.verdicts.checks == 30 and core.consumed == consumed + 12


def test_a_learner_that_folds_from_rollouts_waits_for_them_even_across_a_checkpoint(tmp_path):
    core = _core(fold_rollouts=2)
    run = _Run(core)
    run.train(1, 12)
    for traj in run.tagged(1, "user", 0, [False] * 10) + run.tagged(1, "check", 12, [True] * 10):
        core.take(traj)
    assert core.verdicts.user == {1: 0.0} and core.verdicts.judged == {1: True}  # judged, not yet folded
    assert 1 in core.active.pending
    first, second = run.tagged(1, "fold", 12, [True, True], solved=True)
    core.take(first)
    core.checkpoint(tmp_path)
    again = LearnerCore.restore(tmp_path)
    assert again.verdicts.folds[1][0] == first and again.verdicts.judged == {1: True}
    again.take(second)
    assert again.verdicts.ended == {1: True} and 1 not in again.active.pending and again.active.column == {1: 0}


def test_fold_rollouts_that_never_come_end_the_wait_at_the_next_tasks_episode(caplog):
    core = _core(fold_rollouts=2)
    run = _Run(core)
    run.train(1, 12)
    for traj in run.tagged(1, "check", 12, [True] * 10):
        core.take(traj)
    with caplog.at_level(logging.WARNING, logger="sarl.learner"):
        run.train(3, 1)
    assert core.verdicts.ended == {1: True} and 1 not in core.active.pending
    assert "task 1: no fold rollouts before task 3's episodes" in caplog.text


def test_a_learner_without_end_task_has_its_checks_counted_only():
    core = LearnerCore("cma-es")
    run = _Run(core)
    run.train(1, 3)
    for traj in run.tagged(1, "check", 3, [True] * 10):
        core.take(traj)
    assert core.verdicts.ended == {1: True} and core.verdicts.checks == 10 and core.consumed == 3
