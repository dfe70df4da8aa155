"""Train to criterion (sarl/experiments/chains.py, `_train_task`): a task stops once its deterministic policy
meets the criterion on the check starts (checked at 0 trajectories and every `check_every` after) or at the
cap; checks are counted apart from training; Tune is evaluated on the report's starts at the count it
stopped at, and the curve stays there up to the cap."""

from __future__ import annotations

import pytest

from sarl.experiments.chains import ChainJob, run_chain
from services.agent.evaluation import check_seeds, evaluation_seeds


def test_check_starts_are_a_stream_of_their_own():
    assert not set(check_seeds(10)) & set(evaluation_seeds(50)) and check_seeds(3) == check_seeds(3)


def test_a_task_its_start_solves_stops_at_zero_and_one_it_cannot_runs_to_the_cap():
    # rescue task 9: θ_u succeeds from every start (docs/lifelong.md); task 6: θ_u fails from every one
    job = ChainJob("scratch", "pgpe", 0, (9, 6), budget=4, eval_every=2, n_eval=2, criterion=0.5, check_every=2,
                   n_check=2)  # fmt: skip
    solved, unsolved = run_chain(job)["tasks"]
    assert solved["checks"] == [[0, 1.0]] and solved["solved"] and solved["trajectories"] == 0
    assert solved["check_episodes"] == 2
    assert solved["at"] == [0, 4] and solved["curve"][0] == solved["curve"][1]  # Tune held to the cap
    assert [n for n, _ in unsolved["checks"]] == [0, 2, 4] and not unsolved["solved"]
    assert unsolved["trajectories"] == 4 and unsolved["check_episodes"] == 6
    assert unsolved["at"] == [0, 2, 4]


def test_without_a_criterion_a_record_has_no_checks_and_a_bad_criterion_is_named():
    record = run_chain(ChainJob("scratch", "pgpe", 0, (9,), budget=2, eval_every=2, n_eval=1))["tasks"][0]
    assert "checks" not in record and record["at"] == [0, 2]
    with pytest.raises(ValueError, match="criterion must be in"):
        ChainJob("scratch", "pgpe", 0, (9,), budget=2, eval_every=2, criterion=1.5)


def test_a_lifelong_chain_with_a_log_leaves_its_final_learner_beside_it(tmp_path):
    from sarl.experiments.chains import checkpoint_path
    from services.learner import algorithms

    job = ChainJob("pg-ella", "pgpe", 0, (9, 6), budget=2, eval_every=2, n_eval=1, k=1, log=str(tmp_path / "0007.csv"))
    result = run_chain(job)
    learner = algorithms.load(checkpoint_path(job))
    assert checkpoint_path(job).name == "0007.learner.npz" and learner.name == "pg-ella"
    assert learner.known_tasks() == [6, 9] and learner.model.L.tolist() == result["basis"]["L"]
    scratch = ChainJob("scratch", "pgpe", 0, (9,), budget=2, eval_every=2, n_eval=1, log=str(tmp_path / "0008.csv"))
    run_chain(scratch)
    assert not checkpoint_path(scratch).exists()  # only the lifelong learners' (a basis to restore)


@pytest.mark.parametrize("method", ["pg-ella-fed", "lpg-ftw-fed"])
def test_the_upper_bound_arm_feeds_each_tasks_theta_star_and_starts_later_tasks_from_that_basis(method):
    """pg-ella-fed, lpg-ftw-fed: never trained; each task's Tune is θ*_t's own figure, Start what the basis fed so
    far gives it, and the learner ends holding every task's θ*_t in L (Update evaluated)."""
    from sarl.experiments.lifelong_family import family_report

    stars, _ = family_report()
    tasks = (9, 25, 31)  # three tasks of one kind (b-/left): a basis of two of them should start the third
    job = ChainJob(method, "cma-es", 0, tasks, budget=2, eval_every=2, n_eval=2, k=2, reward="progress",
                   oracle=tuple(tuple(map(tuple, stars[t])) for t in tasks))  # fmt: skip
    out = run_chain(job)
    assert [r["task"] for r in out["tasks"]] == list(tasks) and all("update" in r for r in out["tasks"])
    assert all(r["curve"][1]["success_rate"] >= 0.5 for r in out["tasks"])  # θ*_t's own figure
    assert out["tasks"][2]["start_theta"] != out["tasks"][0]["start_theta"]  # the third starts from the basis
    with pytest.raises(ValueError, match="needs θ\\*_t for each of its tasks"):
        ChainJob(method, "cma-es", 0, tasks, budget=2, eval_every=2)
