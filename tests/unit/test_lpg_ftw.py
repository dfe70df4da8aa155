"""LPG-FTW (services/learner/lpg_ftw.py, lpg_ftw_basis.py) without a simulator: the step in the basis is the
base learner's step in the basis's coordinates, the first k tasks make the columns, later tasks start from
s̄ and move only s, the L-update solves eqs. F4-F5 and replaces a task's terms, and the state round-trips."""

from __future__ import annotations

import numpy as np
import pytest

from services.learner import algorithms, enac, reinforce
from services.learner.gaussian_pg import PGConfig
from services.learner.lpg_ftw import LPGFTWLearner
from services.learner.lpg_ftw_basis import FTWBasis, LPGFTWConfig, basis_step, expansion, surrogate_gradient
from services.learner.pg_ella import PGELLAConfig
from services.learner.pg_ella_basis import gaussian_hessian, to_theta, to_vec
from services.policies import GaussianLinearPolicy, phi

PG = PGConfig(mirror=False, batch_size=5, epsilon=0.05)


def _batch(rng, theta, sigma, n=12, horizon=15):
    """Episodes of θ (2, 2) on the paper's φ over random (d, ω) states, rewarding a fast approach."""
    batch = []
    for _ in range(n):
        states = np.column_stack([rng.uniform(0.3, 3.0, horizon + 1), rng.uniform(-90, 90, horizon + 1)])
        actions = phi(states[:horizon]) @ theta.T + sigma * rng.standard_normal((horizon, 2))
        rewards = actions[:, 0] - 0.5 * np.abs(actions[:, 1] - 0.8 * np.radians(states[:horizon, 1]))
        batch.append((states, actions, rewards))
    return batch


@pytest.mark.parametrize("base,update", [("reinforce", reinforce.update), ("enac", enac.update)])
def test_a_step_in_an_identity_basis_is_the_base_learners_step(base, update):
    """With L = I the coordinates of s are θ's, so eq. F1 must give exactly the base learner's update."""
    rng = np.random.default_rng(0)
    theta, sigma = np.array([[0.3, 0.1], [0.05, 0.6]]), np.array(PG.sigma_init)
    batch = _batch(rng, theta, sigma)
    config = LPGFTWConfig(k=4, mu=0.0, base=base, pg=PG)
    stepped = basis_step(np.eye(4), to_vec(theta), sigma, batch, config, PG)
    expected = update(GaussianLinearPolicy(theta, sigma), batch, PG)
    np.testing.assert_allclose(stepped, to_vec(expected.theta), rtol=1e-10, atol=1e-12)
    assert not np.allclose(stepped, to_vec(theta))


def test_a_step_in_a_basis_moves_theta_only_within_its_span_and_by_the_kl_rule():
    rng = np.random.default_rng(1)
    L = rng.normal(size=(4, 2))
    s, sigma = np.array([0.2, -0.1]), np.array(PG.sigma_init)
    batch = _batch(rng, to_theta(L @ s), sigma)
    new = basis_step(L, s, sigma, batch, LPGFTWConfig(k=2, mu=0.0, pg=PG), PG)
    move = to_theta(L @ (new - s))
    features = [phi(x[: len(r)]) for x, _, r in batch]
    kl = 0.5 * np.mean(np.sum((np.concatenate(features) @ move.T / sigma) ** 2, axis=1))
    assert kl == pytest.approx(PG.epsilon, rel=1e-9)  # eq. S1 measured in θ space


def test_the_l1_term_shrinks_the_code_by_its_proximal_step():
    rng = np.random.default_rng(2)
    L, s, sigma = rng.normal(size=(4, 2)), np.array([0.2, -0.1]), np.array(PG.sigma_init)
    batch = _batch(rng, to_theta(L @ s), sigma)
    plain = basis_step(L, s, sigma, batch, LPGFTWConfig(k=2, mu=0.0, pg=PG), PG)
    sparse = basis_step(L, s, sigma, batch, LPGFTWConfig(k=2, mu=1e6, pg=PG), PG)
    assert np.any(plain != 0) and np.all(sparse == 0)


def test_the_expansion_is_one_objectives_curvature_and_gradient():
    """H is PG-ELLA's Γ unnormalized-then-normalized; H θ + g is H θ̂ with θ̂ the reward-weighted fit of the
    sampled actions, whatever θ the expansion is taken at."""
    rng = np.random.default_rng(3)
    theta, sigma = np.array([[0.3, 0.1], [0.05, 0.6]]), np.array([0.3, 0.5])
    batch = _batch(rng, theta, sigma)
    features, actions = [phi(x[: len(r)]) for x, _, r in batch], [a for _, a, _ in batch]
    returns = np.array([r.mean() for _, _, r in batch])
    h, target = expansion(theta, sigma, features, actions, returns)
    np.testing.assert_allclose(h, gaussian_hessian(features, returns, sigma), rtol=1e-10)
    _, elsewhere = expansion(theta + 0.3, sigma, features, actions, returns)
    np.testing.assert_allclose(target, elsewhere, rtol=1e-8, atol=1e-10)
    _, no_gradient = expansion(theta, sigma, features, actions, returns, gradient_term=False)
    np.testing.assert_allclose(no_gradient, h @ to_vec(theta), rtol=1e-10)
    # g is the derivative of the weighted log-likelihood: a finite difference agrees
    g = surrogate_gradient(theta, sigma, features, actions, returns)
    w = returns - returns.min() + 1e-3 * (np.abs(returns).max() + 1.0)
    w = w / w.mean()

    def loglik(th):
        return np.mean([wi * np.mean(-0.5 * np.sum(((a - f @ th.T) / sigma) ** 2, axis=1))
                        for wi, f, a in zip(w, features, actions, strict=True)])  # fmt: skip

    e = np.zeros(4)
    e[1] = 1e-6
    fd = (loglik(theta + to_theta(e)) - loglik(theta - to_theta(e))) / 2e-6
    assert g[1] == pytest.approx(fd, rel=1e-5)


def test_the_l_update_solves_its_normal_equations_and_replaces_a_tasks_terms():
    rng = np.random.default_rng(4)
    basis = FTWBasis(d=4, k=2, lam=1e-3)
    spd = lambda: (lambda m: m @ m.T + np.eye(4))(rng.normal(size=(4, 4)))  # noqa: E731
    for t in range(3):
        basis.fold(t, rng.normal(size=2), spd(), rng.normal(size=4))
    assert basis.T == 3 and basis.residual() < 1e-10
    A, b = basis.A.copy(), basis.b.copy()
    s, h, target = rng.normal(size=2), spd(), rng.normal(size=4)
    basis.fold(1, s, h, target)
    basis.fold(1, s, h, target)  # the same task again: its terms replaced, never added twice
    old_s, old_h, old_target = s, h, target
    assert basis.T == 3 and basis.residual() < 1e-10
    basis.fold(1, *basis.terms[1])
    np.testing.assert_allclose(basis.terms[1][0], old_s)
    assert not np.allclose(basis.A, A) and not np.allclose(basis.b, b)
    with pytest.raises(ValueError, match=r"need s \(2,\)"):
        basis.fold(5, np.zeros(3), old_h, old_target)
    with pytest.raises(ValueError, match="finite"):
        basis.fold(5, np.zeros(2), old_h, np.full(4, np.nan))


def _run_task(learner, task, rng, sessions=2, end=True):
    """`sessions` learned sessions of `task` from the policy the learner publishes, then its end."""
    for _ in range(sessions):
        policy = learner.acting_policy(task)
        for states, actions, rewards in _batch(rng, policy.theta, policy.sigma, n=learner.config.pg.batch_size):
            learner.observe(task, states, actions, rewards)
    return learner.end_task(task) if end else []


def test_the_first_k_tasks_make_the_columns_and_later_tasks_start_from_their_mean_code():
    rng = np.random.default_rng(5)
    learner = LPGFTWLearner(LPGFTWConfig(k=2, pg=PG))
    assert _run_task(learner, 10, rng) == [] and _run_task(learner, 11, rng) == []  # L is not solved yet
    np.testing.assert_array_equal(learner.basis.L[:, 0], learner.direct[10])
    np.testing.assert_array_equal(learner.basis.L[:, 1], learner.direct[11])
    assert learner.column == {10: 0, 11: 1}
    # the third task starts in the basis at s̄ = (½, ½): the mean θ of the first two
    start = learner.theta(12)
    np.testing.assert_allclose(to_vec(start), (learner.direct[10] + learner.direct[11]) / 2)
    L_before = learner.basis.L.copy()
    _run_task(learner, 12, rng, sessions=1, end=False)  # its training moves s only
    assert 12 not in learner.column and not np.allclose(learner.codes[12], [0.5, 0.5])
    np.testing.assert_array_equal(learner.basis.L, L_before)
    changed = learner.end_task(12)
    assert changed == [10, 11, 12] and learner.basis.T == 3 and learner.basis.residual() < 1e-10
    assert not np.allclose(learner.basis.L, L_before)  # the (k+1)-th task's fold solves eq. F5


def test_a_stream_folds_a_task_when_a_learned_episode_of_another_arrives():
    from tests.helpers import trajectory

    learner = LPGFTWLearner(LPGFTWConfig(k=1, pg=PG))
    for seq in range(5):
        learner.consume(trajectory("tb0", seq, task=3, h=6))
    assert learner.pending == {3} and learner.basis.T == 0
    learner.consume(trajectory("tb0", 5, task=4, h=6))
    assert learner.basis.T == 1 and 3 not in learner.pending and learner.current == 4


def test_frozen_l_keeps_what_later_tasks_trained():
    rng = np.random.default_rng(6)
    learner = LPGFTWLearner(LPGFTWConfig(k=1, update_tasks=2, pg=PG))
    for task in (1, 2):
        _run_task(learner, task, rng)
    L = learner.basis.L.copy()
    assert _run_task(learner, 3, rng) == [] and np.array_equal(learner.basis.L, L) and learner.basis.T == 2
    with pytest.raises(ValueError, match="update_tasks must be >= k"):
        LPGFTWConfig(k=3, update_tasks=2)


def test_the_state_round_trips_bit_for_bit_and_learning_continues_alike(tmp_path):
    rng = np.random.default_rng(7)
    learner = LPGFTWLearner(LPGFTWConfig(k=2, pg=PG))
    for task in (1, 2, 3):
        _run_task(learner, task, rng)
    states, actions, rewards = _batch(rng, learner.theta(4), np.array(PG.sigma_init), n=1)[0]
    learner.observe(4, states, actions, rewards)  # a session in progress
    path = algorithms.save(learner, tmp_path / "ftw.npz")
    restored = algorithms.load(path)
    assert isinstance(restored, LPGFTWLearner) and restored.config == learner.config
    for task in (1, 2, 3, 4):
        np.testing.assert_array_equal(restored.theta(task), learner.theta(task))
    twin = np.random.default_rng(8), np.random.default_rng(8)
    _run_task(learner, 4, twin[0]), _run_task(restored, 4, twin[1])
    np.testing.assert_array_equal(restored.basis.L, learner.basis.L)
    np.testing.assert_array_equal(restored.theta(4), learner.theta(4))


def test_it_adopts_another_learners_policy_and_is_set_from_the_config_files():
    from services.learner.settings import learner_factories

    theta = np.array([[0.2, 0.0], [0.0, 0.9]])
    donor = algorithms.make("reinforce", config=PG)
    donor.tasks.policies[5] = GaussianLinearPolicy(theta, np.array([0.3, 0.5]))
    learner = LPGFTWLearner(LPGFTWConfig(pg=PG))
    assert algorithms.carry_over(donor, learner) == ["policies of tasks [5] from reinforce"]
    np.testing.assert_array_equal(learner.theta(5), theta)
    factories = learner_factories(overrides=("lpg-ftw.k=4", "lpg-ftw.pg.features=rich", "lpg-ftw.pg.mirror=false"))
    config = factories["lpg-ftw"]["config"]
    assert config.k == 4 and config.pg.features == "rich" and LPGFTWLearner(config).basis.d == 20
    with pytest.raises(ValueError, match="unknown LPG-FTW setting"):
        learner_factories(overrides=("lpg-ftw.rank=4",))


def test_a_zero_shot_code_comes_from_the_descriptor_by_either_map():
    """Descriptors made by a dictionary from the codes: a new task's code is recovered from its descriptor
    alone by the code regression (eqs. Z1, Z2r, Z3r) and by TaDeLL's dictionary (eqs. Z1-Z3); the average
    descriptor gives the mean code; a bad descriptor or map is named."""
    from services.learner.descriptors import checked_descriptor, zero_shot_code

    rng = np.random.default_rng(9)
    D_true, offset = rng.normal(size=(6, 3)), rng.normal(size=6)
    codes = rng.normal(size=(30, 3))
    descriptors = codes @ D_true.T + offset
    descriptors[:, 5] = 2.0  # a factor no task varies
    new_code = rng.normal(size=3)
    for how in ("regression", "dictionary"):
        got = zero_shot_code(descriptors, codes, new_code @ D_true.T + offset, ridge=1e-9, mu=0.0, how=how)
        np.testing.assert_allclose(got, new_code, atol=1e-6)
        np.testing.assert_allclose(zero_shot_code(descriptors, codes, descriptors.mean(axis=0), how=how),
                                   codes.mean(axis=0), atol=1e-9)  # fmt: skip
        np.testing.assert_array_equal(zero_shot_code(descriptors[:1], codes[:1], descriptors[3], how=how), codes[0])
    with pytest.raises(ValueError, match="zero-shot map must be one of regression, dictionary, got 'lasso'"):
        zero_shot_code(descriptors, codes, descriptors[0], how="lasso")
    for config in (LPGFTWConfig, PGELLAConfig):  # the learners' settings name the field
        with pytest.raises(ValueError, match="zero_shot_map must be one of regression, dictionary, got 'lasso'"):
            config.from_dict({"zero_shot_map": "lasso"})
        assert config.from_dict({"zero_shot_map": "dictionary"}).zero_shot_map == "dictionary"
    with pytest.raises(ValueError, match=r"has 15 values .* got 14"):
        checked_descriptor(np.zeros(14), 15)
    with pytest.raises(ValueError, match="must be finite"):
        checked_descriptor([0.0, np.inf], 2)


def test_the_code_regression_is_not_pulled_by_factors_that_do_not_shape_the_policy():
    """Two factors set the code and eight others are noise (as friction and payload are to the rescue
    family's θ*): the regression predicts held-out codes well, the dictionary's inversion, which weighs every
    factor alike, does not (the reason the regression is the default: services/learner/descriptors.py)."""
    from services.learner.descriptors import zero_shot_code

    rng = np.random.default_rng(4)
    descriptors = rng.normal(size=(40, 10))
    codes = descriptors[:, :2] @ np.array([[1.0, 0.5], [-0.5, 1.0]]) + 0.05 * rng.normal(size=(40, 2))
    errors = {}
    for how in ("regression", "dictionary"):
        predicted = [zero_shot_code(np.delete(descriptors, t, 0), np.delete(codes, t, 0), descriptors[t], how=how)
                     for t in range(40)]  # fmt: skip
        errors[how] = float(np.sqrt(np.mean((np.array(predicted) - codes) ** 2)))
    assert errors["regression"] < 0.15 < 0.3 < errors["dictionary"], errors


def test_weights_keep_codes_that_solved_nothing_out_of_the_zero_shot_map():
    """Ten tasks whose codes follow their descriptors, and ten whose search failed (codes of noise): at
    equal weights the failures pull a new task's code off, weighted by success (0 for them) they do not;
    equal weights given explicitly are the unweighted map; a negative weight is named."""
    from services.learner.descriptors import zero_shot_code

    rng = np.random.default_rng(6)
    descriptors = rng.normal(size=(20, 4))
    codes = descriptors[:, :2] @ np.array([[1.0, 0.3], [-0.4, 1.0]])
    codes[10:] = 3.0 * rng.normal(size=(10, 2))
    success = np.r_[np.ones(10), np.zeros(10)]
    new = rng.normal(size=4)
    truth = new[:2] @ np.array([[1.0, 0.3], [-0.4, 1.0]])
    equal = zero_shot_code(descriptors, codes, new, ridge=0.1)
    weighted = zero_shot_code(descriptors, codes, new, ridge=0.1, weights=success)
    assert np.linalg.norm(weighted - truth) < 0.1 < 0.5 < np.linalg.norm(equal - truth)
    np.testing.assert_allclose(zero_shot_code(descriptors, codes, new, weights=np.ones(20)),
                               zero_shot_code(descriptors, codes, new), atol=1e-12)  # fmt: skip
    with pytest.raises(ValueError, match="weight >= 0 per task"):
        zero_shot_code(descriptors, codes, new, weights=-success)
    with pytest.raises(ValueError, match="zero_shot_weights must be one of equal, success"):
        LPGFTWConfig(zero_shot_weights="returns")


def test_a_task_never_met_starts_from_its_descriptor_and_the_start_is_kept_with_its_trajectories():
    """Zero-shot through LPG-FTW: once the columns are made and two tasks with descriptors are folded, a
    query with a new task's descriptor is answered from the dictionary, without changing the learner; the
    task's first trajectories (carrying the descriptor) make that start its code. Without a descriptor, s̄."""
    from schemas.messages import DESCRIPTOR_FIELDS

    rng = np.random.default_rng(10)
    learner = LPGFTWLearner(LPGFTWConfig(k=2, pg=PG))
    descriptors = {t: rng.normal(size=len(DESCRIPTOR_FIELDS)) for t in (1, 2, 3, 4, 5)}
    for task in (1, 2, 3, 4):
        learner.descriptors[task] = descriptors[task]  # as their trajectories would have carried them
        _run_task(learner, task, rng)
    mean_start = learner.policy_params(5, 0).theta
    before = learner.state_dict()
    asked = learner.zero_shot_params(5, 0, tuple(descriptors[5]))
    assert not np.allclose(asked.theta, mean_start)  # the descriptor moved the start off s̄
    after = learner.state_dict()
    assert before[0] == after[0] and all(np.array_equal(before[1][k], after[1][k]) for k in before[1])
    learner.descriptors[5] = descriptors[5]
    np.testing.assert_array_equal(learner.theta(5), asked.theta)
    learner._meet(5)
    np.testing.assert_array_equal(learner.theta(5), asked.theta)
    off = LPGFTWLearner(LPGFTWConfig(k=2, pg=PG, zero_shot=False))
    assert off.zero_shot_params(5, 0, tuple(descriptors[5])) == off.policy_params(5, 0)
    with pytest.raises(ValueError, match="has 15 values"):
        learner.zero_shot_params(6, 0, (1.0, 2.0))


def test_a_new_tasks_zero_shot_start_sees_the_last_task_though_a_stream_folds_it_later():
    """In a stream the last task is folded at the first learned episode of another, after the new task's
    start was asked for: the answer is the one the learner gives once the last task is folded (as the
    experiments' explicit end of task leaves it), the learner unchanged by it, and it is the start the new
    task's first trajectory then gives it. Without the fold, the answer would miss the last task."""
    from schemas.messages import DESCRIPTOR_FIELDS

    def trained(end_last: bool) -> LPGFTWLearner:
        rng = np.random.default_rng(11)
        learner = LPGFTWLearner(LPGFTWConfig(k=2, pg=PG))
        for task in (1, 2, 3, 4):
            learner.descriptors[task] = rng.normal(size=len(DESCRIPTOR_FIELDS))
            _run_task(learner, task, rng, end=task < 4 or end_last)
        return learner

    ended, streaming = trained(True), trained(False)
    m = tuple(np.random.default_rng(12).normal(size=len(DESCRIPTOR_FIELDS)))
    assert streaming.pending == {4} and ended.pending == set()
    before = streaming.state_dict()
    asked = streaming.zero_shot_params(5, 0, m)
    np.testing.assert_allclose(asked.theta, ended.zero_shot_params(5, 0, m).theta, rtol=1e-12, atol=1e-12)
    after = streaming.state_dict()  # a query records nothing, the pending fold included
    assert before[0] == after[0] and all(np.array_equal(before[1][k], after[1][k]) for k in before[1])
    unfolded = to_theta(streaming.basis.L @ streaming._zero_shot_code(np.asarray(m)))
    assert not np.allclose(asked.theta, unfolded)  # what the learner as it stands would have said
    streaming.end_task(4)  # what the new task's first learned trajectory does, and then its start
    streaming.descriptors[5] = np.asarray(m)
    streaming._meet(5)
    np.testing.assert_allclose(streaming.theta(5), asked.theta, rtol=1e-12, atol=1e-12)


def test_the_learner_core_answers_a_policy_query_with_a_descriptor_from_the_active_learners_dictionary():
    """The wire's path: trajectories carry their task's descriptor, a query for a task never met carries
    its own; LPG-FTW answers from it, a learner without zero-shot answers as without one."""
    from schemas.messages import DESCRIPTOR_FIELDS
    from services.learner.core import LearnerCore
    from tests.helpers import trajectory

    rng = np.random.default_rng(11)
    core = LearnerCore("lpg-ftw", factories={"lpg-ftw": {"config": LPGFTWConfig(k=1, pg=PG)}})
    seq = 0
    for task in (1, 2, 3):
        m = tuple(rng.normal(size=len(DESCRIPTOR_FIELDS)))
        for _ in range(PG.batch_size):
            core.consume(trajectory("tb0", seq, task=task, h=6).model_copy(update={"task_descriptor": m}))
            seq += 1
    assert set(core.active.descriptors) == {1, 2, 3} and core.active.basis.T == 2  # 1 and 2 folded at switches
    new = tuple(rng.normal(size=len(DESCRIPTOR_FIELDS)))
    assert not np.allclose(core.policy(9, new).theta, core.policy(9).theta)
    plain = LearnerCore("reinforce")
    assert plain.policy(9, new) == plain.policy(9)


def test_a_swap_to_lpg_ftw_and_back_carries_policies_and_resumes_its_state(tmp_path):
    from services.learner.core import LearnerCore
    from tests.helpers import trajectory

    core = LearnerCore("reinforce")
    core.consume(trajectory("tb0", 0, task=3, source="user"))  # clones θ for task 3
    theta = core.policy(3).theta.copy()
    status, published = core.swap("lpg-ftw")
    assert status.active == "lpg-ftw" and any("tasks [3]" in c for c in status.carried_over)
    assert [p.algorithm for p in published] == ["lpg-ftw"] and np.allclose(published[0].theta, theta)
    for seq in range(1, 11):  # a session of task 3 (batch 10) with that policy: the first column, from θ
        core.consume(trajectory("tb0", seq, task=3).model_copy(update={"policy_version": published[0].version}))
    trained = core.policy(3).theta.copy()
    assert not np.allclose(trained, theta) and core.active.column == {3: 0}
    core.swap("reinforce")
    status, _ = core.swap("lpg-ftw")
    assert any("own state" in c for c in status.carried_over) and np.array_equal(core.policy(3).theta, trained)
    core.checkpoint(tmp_path / "ck")
    restored = LearnerCore.restore(tmp_path / "ck")
    assert restored.active_name == "lpg-ftw" and np.array_equal(restored.policy(3).theta, trained)


def test_a_basis_task_folded_before_every_column_is_leaves_l_to_the_later_solve():
    """Interleaved streams: columns 1 and 2 are given out, only 1 is folded, and basis task 3 ends first.
    Its terms join A and b; L is not solved yet and no column is overwritten."""
    rng = np.random.default_rng(12)
    learner = LPGFTWLearner(LPGFTWConfig(k=2, pg=PG))
    _run_task(learner, 1, rng)
    _run_task(learner, 2, rng, end=False)  # column 2 given out, not folded
    L = learner.basis.L.copy()
    assert _run_task(learner, 3, rng) == [] and 3 in learner.basis.terms and 3 not in learner.column
    np.testing.assert_array_equal(learner.basis.L, L)
    assert learner.end_task(2) == [1, 2, 3] and learner.basis.residual() < 1e-10  # the third fold solves


def test_a_swap_to_a_basis_of_another_size_than_the_configured_one_is_refused_naming_both(tmp_path):
    """A checkpoint's LPG-FTW state with k = 2, restored under a configuration asking for k = 4: the swap
    back to it is refused with both sizes and the active learner stays; with the same k it resumes."""
    from services.learner.core import LearnerCore
    from tests.helpers import trajectory

    core = LearnerCore("lpg-ftw", factories={"lpg-ftw": {"config": LPGFTWConfig(k=2, pg=PG)}})
    for seq in range(PG.batch_size):
        core.consume(trajectory("tb0", seq, task=3))
    core.swap("reinforce")
    core.checkpoint(tmp_path / "ck")
    restored = LearnerCore.restore(tmp_path / "ck", factories={"lpg-ftw": {"config": LPGFTWConfig(k=4, pg=PG)}})
    with pytest.raises(ValueError, match=r"basis of d x k = 4 x 2, its configuration asks for 4 x 4"):
        restored.swap("lpg-ftw")
    assert restored.active_name == "reinforce"
    same = LearnerCore.restore(tmp_path / "ck", factories={"lpg-ftw": {"config": LPGFTWConfig(k=2, pg=PG)}})
    status, _ = same.swap("lpg-ftw")
    assert status.active == "lpg-ftw" and same.active.column == {3: 0}


def test_its_policies_carry_the_basis_and_each_tasks_code_for_a_viewer():
    """PolicyParams of LPG-FTW carry L (2 n_features, k) and the task's code s_t, and θ = L s_t for a task
    of the basis (the live view draws them: docs/view.md)."""
    rng = np.random.default_rng(11)
    learner = LPGFTWLearner(LPGFTWConfig(k=2, pg=PG))
    for task in (1, 2, 3):
        _run_task(learner, task, rng)
    params = learner.policy_params(3, 0)
    assert params.latent_basis.shape == (params.theta.size, 2) and params.latent_code.shape == (2,)
    np.testing.assert_array_equal(params.latent_basis, learner.basis.L)
    np.testing.assert_array_equal(params.latent_code, learner.codes[3])
