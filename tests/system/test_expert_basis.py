"""The expert basis (sarl/expert_basis.py): the committed `results/family-basis` is what `sarl basis` makes
(to the last bits LAPACK leaves to its build: numpy 2.4.6 here differs from the recording's by 1e-13 in L),
it holds the report's 40 tasks with their descriptors, and it starts a task it never met from
that task's descriptor; bad arguments are one line."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from sarl import expert_basis
from sarl.demo_unseen import UNSEEN_TASK
from sarl.experiments.chains import family_task
from sarl.experiments.lifelong_family import family_report
from services.learner.core import LearnerCore

pytestmark = pytest.mark.timeout(300)


def test_the_committed_expert_basis_is_what_sarl_basis_makes_and_starts_an_unseen_task_from_its_descriptor():
    committed = LearnerCore.restore(expert_basis.EXPERT_BASIS).instances["pg-ella"]
    fresh = expert_basis.build()
    stars, _ = family_report()
    assert sorted(committed.model.tasks) == sorted(stars) and UNSEEN_TASK not in stars
    assert np.allclose(committed.model.L, fresh.model.L, rtol=1e-9, atol=1e-11)  # the episodes: bit for bit
    for t in stars:
        assert np.allclose(committed.model.tasks[t].s, fresh.model.tasks[t].s, rtol=1e-9, atol=1e-10)
        assert np.array_equal(committed.descriptors[t], family_task(t).descriptor)
    assert committed.config == expert_basis.expert_config()
    m = family_task(UNSEEN_TASK).descriptor
    zero_shot = committed.zero_shot_params(UNSEEN_TASK, 0, m)
    expected = _ridge_zero_shot(committed, np.array(m))
    assert np.allclose(zero_shot.theta, expected) and not np.allclose(expected, expert_basis.mean_theta(committed))


def _ridge_zero_shot(learner, m: np.ndarray) -> np.ndarray:
    """θ̃ = L s̃ (2, n) worked out here, apart from the learner's code: the ridge regression of the centred
    codes on the standardized descriptors (docs/lifelong.md, "Zero-shot"), solved as an augmented least
    squares problem."""
    assert learner.config.zero_shot_map == "regression"
    tasks = list(learner.model.tasks)
    M = np.array([learner.descriptors[t] for t in tasks])
    S = np.array([learner.model.tasks[t].s for t in tasks])
    varies = M.std(axis=0) > 1e-9
    Phi = (M[:, varies] - M[:, varies].mean(axis=0)) / M[:, varies].std(axis=0)
    phi = (m[varies] - M[:, varies].mean(axis=0)) / M[:, varies].std(axis=0)
    ridge = np.sqrt(learner.config.zero_shot_ridge) * np.eye(Phi.shape[1])
    W = np.linalg.lstsq(np.vstack([Phi, ridge]), np.vstack([S - S.mean(axis=0), np.zeros((len(ridge), S.shape[1]))]),
                        rcond=None)[0]  # fmt: skip
    return (learner.model.L @ (S.mean(axis=0) + phi @ W)).reshape(2, -1)


def test_sarl_basis_refuses_bad_arguments_in_one_line(tmp_path):
    done = subprocess.run([sys.executable, "-m", "sarl.cli", "basis", "--k", "0", "--out", str(tmp_path / "b")],
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    assert done.returncode == 2 and done.stderr.strip().splitlines()[-1].startswith("sarl: --k and --episodes")
    assert not (tmp_path / "b").exists()


def test_the_learned_basis_is_the_criterion_studys_pg_ella_on_order_0_and_its_gate_is_recorded(tmp_path):
    """`sarl basis --learned` (issue 38, the demo's learned basis): the committed `results/learned-basis` is
    the learner that PG-ELLA's chain on order 0 of the criterion study left, its gate on the unseen task is
    in gate.json (measured on the demo's 50 starts: it misses, so the demo keeps the expert basis), and a
    checkpoint of another learner is refused naming what it holds."""
    import json

    from services.learner import algorithms
    from services.learner.cma_es import CMAES

    chain = expert_basis.from_chain(expert_basis.LEARNED_CHAIN)
    committed = LearnerCore.restore(expert_basis.LEARNED_BASIS).instances["pg-ella"]
    assert np.array_equal(committed.model.L, chain.model.L) and sorted(committed.model.tasks) == sorted(
        chain.model.tasks
    )
    assert chain.config.base == "cma-es" and chain.config.fold == "solved" and chain.model.T == 24
    gate = json.loads((expert_basis.LEARNED_BASIS / "gate.json").read_text())
    assert gate["chain"] == "results/lifelong-family-criterion/episodes/0011.learner.npz" and gate["starts"] == 50
    assert gate["holds"] is False and gate["start"] - max(gate["pi_u"], gate["mean_theta"]) < 0.30
    few = expert_basis.gate(chain, UNSEEN_TASK, 4, "exit", 0.30)  # the measurement itself, on a few starts
    assert set(few) >= {"start", "pi_u", "mean_theta", "holds"} and few["starts"] == 4
    algorithms.save(CMAES(), tmp_path / "cma.npz")
    with pytest.raises(ValueError, match="holds a CMAES; the demo restores a PG-ELLA basis"):
        expert_basis.from_chain(tmp_path / "cma.npz")
