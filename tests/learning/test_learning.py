"""The in-process learning harness behind `sarl bench learning`: the learner's own policy drives every
training episode, evaluations fall where the job says, and a wrong learner is refused."""

from __future__ import annotations

import numpy as np
import pytest

from sarl.in_process import LearnJob, learn, make_learner
from services.policies import THETA_USER
from services.world_control.tasks import paper_task


def test_a_job_trains_through_consume_and_evaluates_on_schedule():
    job = LearnJob(
        "reinforce", paper_task(1), seed=0, budget=4, eval_every=2, n_eval=2, pg={"initial": "user", "batch_size": 2}
    )
    result = learn(job)
    assert result.trajectories == [0, 2, 4] and [e.episodes for e in result.evaluations] == [2, 2, 2]
    np.testing.assert_array_equal(result.theta_at_evaluations[0], THETA_USER)  # it starts where it says
    assert not np.allclose(result.theta, THETA_USER)  # two batches of 2 reached consume and stepped θ
    assert learn(job).theta == result.theta  # seeded: the same run twice


def test_a_job_learns_the_skidding_task_from_pi_u():
    """REINFORCE from θ_u on task 3, (10, 0.1), where π_u skids out: 60 trajectories take seed 0 from π_u's
    10% to all of 10 held-out evaluation starts (one seed of a seeded run: how often over seeds is
    `sarl bench learning`'s figure; seeds 1 and 2 of this budget stay near π_u)."""
    job = LearnJob("reinforce", paper_task(3), seed=0, budget=60, eval_every=30, n_eval=10, pg={"initial": "user"})
    result = learn(job)
    start, end = result.evaluations[0], result.evaluations[-1]
    assert start.success_rate <= 0.2 and end.success_rate >= 0.9, (start, end)
    assert end.mean_return > start.mean_return + 50


def test_only_pg_learners_run_as_jobs():
    with pytest.raises(ValueError, match="PG learner"):
        make_learner("q-learning", {})
    assert make_learner("pg-ella", {"batch_size": 4}).config.pg.batch_size == 4
