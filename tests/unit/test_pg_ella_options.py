"""PG-ELLA's learner options for its weak points (docs/pgella.md, "Warm starts"): the spread warm start,
L frozen after N tasks, and that both survive a checkpoint. Pure numpy: sessions of synthetic episodes."""

from __future__ import annotations

import numpy as np
import pytest

from services.learner.gaussian_pg import PGConfig
from services.learner.pg_ella import PGELLAConfig, PGELLALearner
from services.learner.pg_ella_basis import to_vec


def _episodes(rng, theta: np.ndarray, n: int, good: np.ndarray):
    """n episodes of 10 steps whose return is higher the closer the actions are to `good`'s."""
    out = []
    for _ in range(n):
        states = np.column_stack((rng.uniform(0.5, 3.0, 11), rng.uniform(-90, 90, 11)))
        d, w = states[:-1, 0], np.radians(states[:-1, 1])
        phi = np.column_stack((d * np.cos(w), w))
        actions = phi @ theta.T + rng.normal(0, 0.3, (10, 2))
        rewards = -np.sum((actions - phi @ good.T) ** 2, axis=1)
        out.append((states, actions, rewards))
    return out


def _train(learner, task, rng, good, sessions):
    for _ in range(sessions * learner.config.pg.batch_size):
        theta = learner.acting_policy(task).theta
        learner.observe(task, *_episodes(rng, theta, 1, good)[0])


def _learner(**options) -> PGELLALearner:
    return PGELLALearner(PGELLAConfig(k=2, pg=PGConfig(initial="user", batch_size=4), **options))


def test_spread_warm_start_keeps_the_step_direction_in_code_space_and_makes_it_one_task_spread_long():
    """Both options see the same exploratory session (same draws); `step` encodes mean + one base step,
    `spread` moves the code in the same direction to Mahalanobis distance 1 under the observed codes."""
    goods = [np.array([[0.2 + 0.2 * t, 0.0], [0.0, 2.0 + t]]) for t in range(4)]
    moves, lengths = {}, {}
    for option in ("step", "spread"):
        learner, rng = _learner(warm_start=option), np.random.default_rng(1)
        for t, good in enumerate(goods[:3]):
            _train(learner, t, rng, good, 3)
        _train(learner, 9, rng, goods[3], 1)  # the new task's exploratory session
        codes = np.array([m.s for m in learner.model.tasks.values()])
        s = np.linalg.lstsq(learner.model.L, to_vec(learner.acting_policy(9).theta), rcond=None)[0]
        moves[option] = s - codes.mean(axis=0)
        spread = np.cov(codes.T) + 1e-9 * np.eye(2)
        lengths[option] = float(np.sqrt(moves[option] @ np.linalg.solve(spread, moves[option])))
    cosine = moves["step"] @ moves["spread"] / np.linalg.norm(moves["step"]) / np.linalg.norm(moves["spread"])
    assert cosine == pytest.approx(1.0, abs=1e-4)
    assert lengths["spread"] == pytest.approx(1.0, rel=1e-3)
    assert abs(lengths["step"] - 1.0) > 0.05
    with pytest.raises(ValueError, match="warm_start"):
        PGELLAConfig(warm_start="leap")


def test_observe_tasks_freezes_L_and_later_tasks_are_encoded_only():
    rng = np.random.default_rng(2)
    learner = _learner(observe_tasks=2)
    for t in range(2):
        _train(learner, t, rng, np.array([[0.3, 0.0], [0.0, 2.5]]), 2)
    frozen = learner.model.L.copy()
    _train(learner, 5, rng, np.array([[0.1, 0.0], [0.0, 4.0]]), 3)
    assert np.array_equal(learner.model.L, frozen) and learner.model.T == 2
    assert 5 in learner.encoded and 5 in learner.modelled_tasks()
    assert np.allclose(learner.theta(5).reshape(-1), frozen @ learner.encoded[5])
    restored = PGELLALearner.from_state(*learner.state_dict())
    assert np.array_equal(restored.encoded[5], learner.encoded[5])
    assert restored.config.observe_tasks == 2
    assert (
        PGELLAConfig.from_dict({"warm_start": "spread", "seeding": "residual", "observe_tasks": 3}).observe_tasks == 3
    )
    with pytest.raises(ValueError, match="unknown PG-ELLA setting"):
        PGELLAConfig.from_dict({"warmstart": "spread"})


def _described(task: int, seq: int, m: tuple[float, ...] | None, version: int = 10**6):
    """A learned trajectory of `task` carrying descriptor `m`, of a version newer than any published (an
    on-policy learner takes it)."""
    from tests.helpers import trajectory

    t = trajectory("tb0", seq, task=task, h=6).model_copy(update={"policy_version": version})
    return t.model_copy(update={"task_descriptor": m}) if m else t


def _pg_ella_core(zero_shot: bool = True):
    from services.learner.core import LearnerCore
    from services.learner.gaussian_pg import PGConfig
    from services.learner.pg_ella import PGELLAConfig

    config = PGELLAConfig(k=1, pg=PGConfig(mirror=False, batch_size=3), zero_shot=zero_shot)
    return LearnerCore("pg-ella", factories={"pg-ella": {"config": config}})


def test_pg_ella_starts_a_described_new_task_from_its_descriptor_and_steps_from_there():
    """Zero-shot in PG-ELLA: with two observed tasks that carry descriptors, a query for a task never met is
    answered by L s̃ from the query's descriptor (the learner unchanged); that task's first session is a
    step from it, observed into L, where without zero-shot it is an exploratory session that is only
    encoded. Trajectories without descriptors leave PG-ELLA as it was (bit-equal to zero-shot off)."""
    from schemas.messages import DESCRIPTOR_FIELDS

    rng = np.random.default_rng(3)
    m = {t: tuple(rng.normal(size=len(DESCRIPTOR_FIELDS))) for t in (1, 2, 3, 9)}
    runs = {}
    for zero_shot in (True, False):
        core, seq = _pg_ella_core(zero_shot), 0
        for task in (1, 2, 3):
            for _ in range(2 * 3):  # two sessions: the exploratory one and one observed
                core.consume(_described(task, seq, m[task]))
                seq += 1
        runs[zero_shot] = (core, seq)
    core, seq = runs[True]
    learner = core.active
    assert set(learner.model.tasks) == {1, 2, 3} and set(learner.descriptors) == {1, 2, 3}
    before = learner.state_dict()
    asked = core.policy(9, m[9])
    assert not np.allclose(asked.theta, core.policy(9).theta)  # off the basis's mean policy
    after = learner.state_dict()
    assert before[0] == after[0] and before[1].keys() == after[1].keys()
    assert all(np.array_equal(before[1][k], after[1][k]) for k in before[1])
    off, off_seq = runs[False]
    assert off.policy(9, m[9]) == off.policy(9)
    for n in range(3):  # task 9's first session, run with the policy the query gave
        core.consume(_described(9, seq + n, m[9]))
        off.consume(_described(9, off_seq + n, m[9]))
    assert 9 in learner.model.tasks and 9 not in off.active.model.tasks

    plain, quiet = _pg_ella_core(True), _pg_ella_core(False)
    for seq in range(12):
        for core in (plain, quiet):
            core.consume(_described(1 + seq // 6, seq, None))
    a, b = plain.active.state_dict(), quiet.active.state_dict()
    assert {k: v for k, v in a[0].items() if k != "config"} == {k: v for k, v in b[0].items() if k != "config"}
    assert a[1].keys() == b[1].keys() and all(np.array_equal(a[1][k], b[1][k]) for k in a[1])


def _trajectory(task: int, seq: int, rng):
    from schemas.messages import Trajectory

    (states, actions, rewards), h = _episodes(rng, np.zeros((2, 2)), 1, np.eye(2))[0], 10
    return Trajectory(episode=seq, seq=seq, task_index=task, states=states, discrete_states=np.zeros((h + 1, 4), int),
                      actions=actions, action_indices=np.full(h, -1), rewards=rewards, terminated=False,
                      truncated=True, success=False)  # fmt: skip


def test_a_task_left_for_another_publishes_its_model_policy_and_resumes_from_it():
    """publish = model (the default): once a learned episode of another task arrives, the task publishes
    θ = L s⁽ᵗ⁾ (what Final measures) and a return to it starts its α there; publish = alpha keeps α."""
    rng = np.random.default_rng(3)
    by_option = {}
    for option in ("model", "alpha"):
        learner = _learner(publish=option)
        for seq, task in enumerate((1, 1, 1, 1, 2)):
            changed = learner.consume(_trajectory(task, seq, np.random.default_rng(seq)))
        by_option[option] = (learner, changed)
    model, changed = by_option["model"]
    alpha_learner, _ = by_option["alpha"]
    assert 1 in changed  # left: its published policy changed
    assert np.allclose(model.policy_params(1, 0).theta, model.theta(1))
    assert not np.allclose(to_vec(model.theta(1)), model.alpha[1])  # (L s is not α: the test means something)
    assert np.allclose(alpha_learner.policy_params(1, 0).theta.reshape(-1), alpha_learner.alpha[1])
    left_at = to_vec(model.theta(1))
    model.consume(_trajectory(1, 10, rng))  # back to task 1 (one episode of a session of 4): α starts from L s
    assert np.array_equal(model.alpha[1], left_at) and 1 not in model.left
    again = PGELLALearner.from_state(*model.state_dict())
    assert again.left == model.left and again.current == model.current == 1
    with pytest.raises(ValueError, match="publish"):
        PGELLAConfig(publish="theta")


def test_with_fold_solved_only_a_task_that_met_its_criterion_enters_the_basis():
    """fold = solved: sessions step α but leave L alone; end_task(t, solved) folds the task's last (α, Γ) in
    only when it met its criterion, and a failed task keeps its own α (and is no zero-shot neighbour)."""
    learner, rng = _learner(fold="solved"), np.random.default_rng(2)
    goods = [np.array([[0.3, 0.0], [0.0, 2.5]]), np.array([[0.6, 0.0], [0.0, 3.5]])]
    _train(learner, 1, rng, goods[0], 3)
    assert learner.model.T == 0 and 1 in learner.unfolded  # trained, not folded
    alpha = learner.alpha[1].copy()
    assert learner.end_task(1, solved=False) == [] and learner.model.T == 0
    assert np.array_equal(learner.alpha[1], alpha) and learner.modelled_tasks() == []
    _train(learner, 2, rng, goods[1], 3)
    again = PGELLALearner.from_state(*learner.state_dict())  # the verdict still to come survives a checkpoint
    assert np.array_equal(again.unfolded[2], learner.unfolded[2])
    assert learner.end_task(2, solved=True) == [2] and list(learner.model.tasks) == [2]
    assert np.allclose(learner.model.tasks[2].alpha, learner.alpha[2])
    session = _learner()  # fold = session, the paper's: every session already went into L
    _train(session, 1, np.random.default_rng(2), goods[0], 3)
    assert session.model.T == 1 and session.end_task(1, solved=False) == []
    with pytest.raises(ValueError, match="fold"):
        PGELLAConfig(fold="never")
