"""The zero-shot experiment's held-out starts (sarl/experiments/zero_shot.py): pure, no simulator."""

from __future__ import annotations

import numpy as np

from sarl.experiments.zero_shot import held_out_starts


def test_a_held_out_start_comes_from_the_other_tasks_only_and_recovers_a_task_the_basis_explains():
    """θ of every task = θ̄ + B s with s linear in two of six descriptor factors: the regression map at
    k = 2 gives a held-out task's θ up to its ridge's shrinkage (under a tenth of the mean θ's miss), whatever
    that task's own θ was; every name is there."""
    rng = np.random.default_rng(3)
    descriptors = rng.normal(size=(25, 6))
    codes = descriptors[:, :2] @ np.array([[1.0, -0.5], [0.3, 1.0]])
    basis, centre = rng.normal(size=(20, 2)), rng.normal(size=20)
    thetas = (centre + codes @ basis.T).reshape(25, 2, 10)
    starts = held_out_starts(thetas, descriptors, 4, [2, 3])
    assert set(starts) == {"regression k=2", "dictionary k=2", "regression k=3", "dictionary k=3", "theta regression"}
    miss = lambda theta: float(np.abs(theta - thetas[4]).max())  # noqa: E731
    assert miss(starts["regression k=2"]) < miss(np.delete(thetas, 4, 0).mean(axis=0)) / 10
    assert starts["regression k=2"].shape == (2, 10)
    spoiled = thetas.copy()
    spoiled[4] += 100.0  # the task's own θ takes no part in its start
    again = held_out_starts(spoiled, descriptors, 4, [2, 3])
    for name, theta in starts.items():
        np.testing.assert_allclose(again[name], theta, atol=1e-9)
