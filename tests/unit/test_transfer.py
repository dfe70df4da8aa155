"""Naive transfer as a learner option (`PGConfig.transfer`) and PG-ELLA's first task from θ_u: what a new
task starts from, in process and after a checkpoint (the services' path to the lifelong baselines)."""

from __future__ import annotations

import numpy as np
import pytest

from services.learner import algorithms
from services.learner.gaussian_pg import PG_SIGMA, PGConfig
from services.learner.pg_ella import PGELLAConfig, PGELLALearner
from services.policies import THETA_USER, GaussianLinearPolicy, gaussian_params


def _learner(transfer: str):
    return algorithms.make("reinforce", config=PGConfig(initial="user", transfer=transfer))


def _set(learner, task: int, theta) -> None:
    learner.adopt(gaussian_params("reinforce", task, 0, GaussianLinearPolicy(np.array(theta), np.array([0.9, 0.9]))))


def test_a_new_task_starts_from_the_previous_or_the_mean_theta_and_sigma_afresh():
    a, b = [[0.2, 0.0], [0.0, 3.0]], [[0.4, 0.0], [0.0, 5.0]]
    starts = {}
    for transfer in ("none", "previous", "mean"):
        learner = _learner(transfer)
        assert np.array_equal(learner.policy(1).theta, THETA_USER)  # the first task: initial
        _set(learner, 1, a)
        _set(learner, 2, b)
        starts[transfer] = learner.policy(7)
    assert np.array_equal(starts["none"].theta, THETA_USER)
    assert np.array_equal(starts["previous"].theta, np.array(b))
    assert np.allclose(starts["mean"].theta, (np.array(a) + np.array(b)) / 2)
    assert all(np.array_equal(p.sigma, np.array(PG_SIGMA)) for p in starts.values())
    with pytest.raises(ValueError, match="transfer"):
        PGConfig(transfer="last")


def test_previous_is_the_task_met_last_even_after_a_checkpoint():
    learner = _learner("previous")
    for task, k in ((10, 0.1), (2, 0.3)):  # met in this order; as numbers, 2 sorts first
        _set(learner, task, [[k, 0.0], [0.0, 2.0]])
    restored = type(learner).from_state(*learner.state_dict())
    assert restored.policy(5).theta[0, 0] == pytest.approx(0.3)


def test_pg_ella_with_initial_user_starts_its_first_task_from_theta_u_and_later_ones_from_its_basis():
    learner = PGELLALearner(PGELLAConfig(pg=PGConfig(initial="user", batch_size=2)))
    assert np.array_equal(learner.acting_policy(4).theta, THETA_USER)
    zero = PGELLALearner(PGELLAConfig())
    assert np.array_equal(zero.acting_policy(4).theta, np.zeros_like(THETA_USER))
