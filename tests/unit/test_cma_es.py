"""CMA-ES (services/learner/cma_es.py): the strategy's generation (eqs. C1-C5) finds a known optimum far
from its start, growing σ on the way; the learner runs it over the parameter-exploring wire (the agent's z
through A, with A Aᵀ = C), steps once a generation, checkpoints mid-generation bit for bit, and refuses a z
of the wrong length. As the lifelong learners' base: PG-ELLA folds its searches' means; LPG-FTW searches a
column task's θ, a basis task's code, a growing task's [s; ε] (`grow`), and with `fold = "solved"`,
`fallback` and `fold_rollouts` takes only solved tasks into L, leaves a stalled basis search, and folds
fresh rollouts."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from schemas.codec import decode, encode
from schemas.messages import PolicyParams
from services.features import RICH
from services.learner import algorithms
from services.learner.cma_es import CMAES, Constants, Search, default_population, update
from services.learner.gaussian_pg import PGConfig
from services.learner.lpg_ftw import LPGFTWLearner
from services.learner.lpg_ftw_basis import LPGFTWConfig
from services.learner.pg_ella import PGELLAConfig, PGELLALearner
from services.policies import ParameterExploringPolicy, from_params
from tests.helpers import exploring_episode

RICH_PG = PGConfig(features=RICH.name, mirror=False, initial="zero", cma_sigma=0.5)


def _minimize(target: np.ndarray, sigma0: float, generations: int, rng: np.random.Generator) -> list[Search]:
    """The strategy alone on the return −‖x − target‖²; every generation's search."""
    search = Search.start(np.zeros(target.size), sigma0)
    k = Constants.of(target.size, default_population(target.size))
    out = [search]
    for _ in range(generations):
        steps = search.sqrt_cov() @ rng.standard_normal((target.size, k.lam))
        candidates = search.mean + search.sigma * steps.T
        search = update(search, steps.T, -np.sum((candidates - target) ** 2, axis=1), k)
        out.append(search)
    return out


def test_the_tutorials_constants():
    k = Constants.of(20, default_population(20))
    assert k.lam == 12 and len(k.weights) == 6 and np.isclose(k.weights.sum(), 1.0)
    assert np.all(np.diff(k.weights) < 0)  # the better a candidate, the more it weighs
    assert 3.0 < k.mu_eff < 4.0 and 0 < k.c_1 + k.c_mu < 1
    with pytest.raises(ValueError, match="population of at least 2"):
        Constants.of(20, 1)


def test_a_far_optimum_is_reached_and_sigma_grows_toward_it():
    """The bias a rescue task needs is several units from θ_u: σ₀ = 0.5 must grow to cross that distance."""
    target = np.full(20, 3.0)
    searches = _minimize(target, 0.5, 150, np.random.default_rng(0))
    assert max(s.sigma for s in searches[:40]) > 2 * 0.5  # eq. C3 lengthens the steps while they agree
    assert np.linalg.norm(searches[-1].mean - target) < 1e-2 * np.linalg.norm(target)
    assert searches[-1].sigma < 0.05  # and shortens them at the optimum


def test_the_covariance_learns_an_ill_conditioned_valley():
    """On −Σ 10^(3i/(n−1)) x_i², C's eigenvalues spread out along the curvature (the smallest axis last)."""
    n, rng = 6, np.random.default_rng(3)
    scales = 10.0 ** (3 * np.arange(n) / (n - 1))
    search, k = Search.start(np.ones(n), 0.5), Constants.of(n, default_population(n))
    for _ in range(200):
        steps = search.sqrt_cov() @ rng.standard_normal((n, k.lam))
        x = search.mean + search.sigma * steps.T
        search = update(search, steps.T, -(x**2) @ scales, k)
    assert np.sum(search.mean**2 * scales) < 1e-6
    variances = np.diag(search.cov)
    assert variances[0] > 10 * variances[-1]  # more spread where the valley is flat


def test_the_learner_steps_once_a_generation_over_the_wire_and_finds_the_optimum():
    learner = algorithms.make("cma-es", config=RICH_PG)
    lam = learner.searches.constants().lam
    target = np.random.default_rng(1).normal(size=(2, RICH.n))
    rng, start = np.random.default_rng(2), np.linalg.norm(target)
    for seq in range(60 * lam):
        params = decode(PolicyParams, encode(learner.policy_params(4, seq)))
        policy = from_params(params)
        assert isinstance(policy, ParameterExploringPolicy)
        g = learner.searches.generations[4]
        assert np.allclose(params.noise_basis @ params.noise_basis.T, g.search.cov)  # A Aᵀ = C
        assert params.parameter_sigma == g.search.sigma
        run, z = policy.draw(rng)
        changed = learner.consume(exploring_episode(4, z, -float(np.sum((run.theta - target) ** 2)), seq))
        assert changed == ([4] if (seq + 1) % lam == 0 else [])  # the policy moves at a generation's end
    end = np.linalg.norm(learner.tasks.policy(4).theta - target)
    assert end < 0.05 * start, (start, end)
    assert learner.tasks.updates[4] == 60


def test_a_checkpoint_mid_generation_restores_bit_for_bit():
    learner = algorithms.make("cma-es", config=RICH_PG)
    rng = np.random.default_rng(5)
    for seq in range(learner.searches.constants().lam + 3):
        run, z = from_params(learner.policy_params(2, seq)).draw(rng)
        learner.consume(exploring_episode(2, z, float(run.theta.sum()), seq))
    fresh = algorithms.make("cma-es", config=RICH_PG)  # a generation just begun holds no steps yet
    fresh.policy_params(2, 0)
    assert CMAES.from_state(*fresh.state_dict()).searches.generations[2].steps == []
    again = CMAES.from_state(*learner.state_dict())
    for a, b in ((learner, again), (again, learner)):
        assert a.config == b.config and a.known_tasks() == b.known_tasks()
    g, h = learner.searches.generations[2], again.searches.generations[2]
    assert np.array_equal(g.search.cov, h.search.cov) and g.search.sigma == h.search.sigma
    assert np.array_equal(np.array(g.steps), np.array(h.steps)) and g.returns == h.returns
    # the same episodes after the restore take both to the same next generation
    for seq in range(20, 20 + learner.searches.constants().lam):
        z = rng.normal(size=2 * RICH.n)
        for x in (learner, again):
            x.consume(exploring_episode(2, z, float(z.sum()), seq))
    assert np.array_equal(learner.tasks.policy(2).theta, again.tasks.policy(2).theta)


def test_a_wrong_length_z_is_refused_naming_it_and_an_adoption_restarts_the_search():
    learner = algorithms.make("cma-es", config=RICH_PG)
    with pytest.raises(ValueError, match="3 entries, CMA-ES searches 20"):
        learner.consume(exploring_episode(1, np.zeros(3), 0.0))
    theta = np.full((2, RICH.n), 0.25)
    other = algorithms.make("reinforce", config=replace(RICH_PG, initial="user"))
    for seq in range(3):  # a generation under way, then another learner's θ: a fresh search there
        learner.consume(exploring_episode(1, np.ones(2 * RICH.n), 1.0, seq))
    assert learner.adopt(other.policy_params(1, 0).model_copy(update={"theta": theta}))
    assert np.array_equal(from_params(learner.policy_params(1, 1)).theta, theta)
    fresh = learner.searches.generations[1]
    assert np.array_equal(fresh.search.mean, theta.reshape(-1)) and fresh.steps == []
    assert fresh.search.sigma == RICH_PG.cma_sigma and fresh.search.generation == 0
    with pytest.raises(ValueError, match="cma_sigma"):
        replace(RICH_PG, cma_sigma=0.0)


def test_the_first_covariance_favours_the_controllers_weights_and_the_constants():
    learner = algorithms.make("cma-es", config=replace(RICH_PG, cma_other_variance=0.05))
    params = learner.policy_params(3, 0)
    expected = np.where(RICH.controller_mask, 1.0, 0.05).reshape(-1)
    assert np.allclose(params.noise_basis @ params.noise_basis.T, np.diag(expected))
    assert RICH.controller_mask.sum() == 4 and RICH.controller_mask[1, RICH.labels.index("ω")]
    with pytest.raises(ValueError, match="cma_other_variance"):
        replace(RICH_PG, cma_other_variance=0.0)


def test_pg_ella_with_cma_es_takes_a_generation_a_session_and_folds_its_mean():
    """base = cma-es: the published policy is the task's α explored through its search; after λ episodes one
    generation steps α (eqs. C1-C5) and PG-ELLA folds the new α into L; the state round-trips mid-generation."""

    learner = PGELLALearner(PGELLAConfig(k=1, base="cma-es", pg=RICH_PG))
    lam = learner.searches.constants().lam
    target = np.random.default_rng(6).normal(size=(2, RICH.n))
    rng = np.random.default_rng(7)
    for seq in range(lam * 30):
        params = learner.policy_params(1, seq)
        g = learner.searches.generations[1]
        assert np.array_equal(params.theta.reshape(-1), g.search.mean) and params.parameter_sigma == g.search.sigma
        run, z = from_params(params).draw(rng)
        changed = learner.consume(exploring_episode(1, z, -float(np.sum((run.theta - target) ** 2)), seq))
        assert changed == ([1] if (seq + 1) % lam == 0 else [])
    assert learner.model.T == 1 and learner.updates[1] == 30
    assert np.array_equal(learner.alpha[1], learner.searches.generations[1].search.mean)  # α is the search's mean
    assert np.linalg.norm(learner.alpha[1] - target.reshape(-1)) < 0.5 * np.linalg.norm(target)
    learner.consume(exploring_episode(1, rng.normal(size=2 * RICH.n), -1.0, 500))  # mid-generation
    again = PGELLALearner.from_state(*learner.state_dict())
    assert again.policy_params(1, 0) == learner.policy_params(1, 0)
    assert again.searches.generations[1].returns == learner.searches.generations[1].returns
    with pytest.raises(ValueError, match="base learner must be one of"):
        LPGFTWConfig(base="cmaes")


def test_lpg_ftw_with_cma_es_searches_a_column_tasks_theta_and_a_later_tasks_code():
    """base = cma-es, k = 1: the first task searches θ (directions A, d × d); once folded, a later task
    searches its code s (directions L A, d × k), steps s once a generation of the code's λ, and the state
    round-trips mid-generation."""

    learner = LPGFTWLearner(LPGFTWConfig(k=1, base="cma-es", pg=RICH_PG, zero_shot=False))
    rng, d = np.random.default_rng(8), 2 * RICH.n
    lam_theta, lam_code = learner.searches.constants(d).lam, learner.searches.constants(1).lam
    seq = 0
    for _ in range(2 * lam_theta):
        params = learner.policy_params(1, seq)
        assert params.noise_basis.shape == (d, d)
        run, z = from_params(params).draw(rng)
        learner.consume(exploring_episode(1, z, -float(np.sum((run.theta - 1.0) ** 2)), seq))
        seq += 1
    learner.end_task(1)
    assert learner.updates[1] == 2 and learner.basis.T == 1  # folded: L's column is its θ
    assert np.array_equal(learner.basis.L[:, 0], learner.direct[1])
    code = learner.codes.get(2, learner._mean_code()).copy()
    for i in range(lam_code):
        params = learner.policy_params(2, seq)
        assert params.noise_basis.shape == (d, 1)  # the search is in L's span
        assert np.allclose(params.noise_basis, learner.basis.L @ learner.searches.generations[2].root)
        run, z = from_params(params).draw(rng)
        assert z.shape == (1,)
        changed = learner.consume(exploring_episode(2, z, -float(np.sum((run.theta - 2.0) ** 2)), seq))
        assert (2 in changed) == (i == lam_code - 1)
        seq += 1
    assert not np.array_equal(learner.codes[2], code) and learner.updates[2] == 1
    learner.consume(exploring_episode(2, np.array([0.1]), -1.0, seq))  # mid-generation
    again = LPGFTWLearner.from_state(*learner.state_dict())
    assert again.policy_params(2, 0) == learner.policy_params(2, 0)


def test_lpg_ftw_with_fold_solved_builds_its_columns_only_from_solved_tasks():
    """fold = solved, k = 2: task 1 solves and makes column 0; task 2 fails, keeps the θ it trained and gives
    its column back; task 3 solves and takes column 1; a later task's start comes from tasks 1 and 3 only."""

    learner = LPGFTWLearner(LPGFTWConfig(k=2, base="cma-es", pg=RICH_PG, zero_shot=False, fold="solved"))
    rng, seq = np.random.default_rng(9), 0
    for task, solved in ((1, True), (2, False), (3, True)):
        for _ in range(learner.searches.constants(2 * RICH.n).lam):
            run, z = from_params(learner.policy_params(task, seq)).draw(rng)
            learner.consume(exploring_episode(task, z, -float(np.sum((run.theta - task) ** 2)), seq))
            seq += 1
        trained = learner.theta(task).copy()
        learner.end_task(task, solved)
        assert np.array_equal(learner.theta(task), trained)  # the task keeps what it trained, folded or not
    assert learner.column == {1: 0, 3: 1} and learner.kept == {2} and 2 not in learner.codes
    assert np.array_equal(learner.basis.L[:, 1], learner.direct[3])  # column 1 is the solved task's θ
    assert np.allclose(learner._mean_code(), np.mean([np.eye(2)[0], np.eye(2)[1]], axis=0))  # 1 and 3 only
    again = LPGFTWLearner.from_state(*learner.state_dict())
    assert again.kept == {2} and np.array_equal(again.theta(2), learner.theta(2))
    with pytest.raises(ValueError, match="fold must be one of"):
        LPGFTWConfig(fold="session")


def test_lpg_ftw_fallback_leaves_the_span_after_two_checks_without_gain_and_keeps_what_it_trains():
    """fallback: a basis task whose checks go 0.2, 0.2, 0.1 (no gain over two) searches all of θ from θ_u
    when θ_u did better on the check starts (else from L s); folded, it keeps its θ as L s + r."""
    from services.policies import user_theta

    learner = LPGFTWLearner(LPGFTWConfig(k=1, base="cma-es", pg=replace(RICH_PG, initial="user"),
                                         zero_shot=False, fallback=True))  # fmt: skip
    rng, seq, d = np.random.default_rng(10), 0, 2 * RICH.n

    def train(task: int, generations: int = 1) -> None:
        nonlocal seq
        for _ in range(generations * learner.searches.constants(learner._search_mean(task)[0].size).lam):
            run, z = from_params(learner.policy_params(task, seq)).draw(rng)
            learner.consume(exploring_episode(task, z, -float(np.sum((run.theta - 1.0) ** 2)), seq))
            seq += 1

    train(1)
    learner.end_task(1)
    train(2)
    assert learner.policy_params(2, 0).noise_basis.shape == (d, 1)  # in L's span
    assert learner.observe_check(2, 0.2, user_success=0.5) == [] and learner.observe_check(2, 0.2, 0.5) == []
    assert learner.observe_check(2, 0.1, user_success=0.5) == [2] and learner.full == {2}
    assert np.array_equal(learner.theta(2), user_theta(RICH.name))  # θ_u did better than any check of L s
    assert learner.policy_params(2, 0).noise_basis.shape == (d, d)  # all of θ now
    train(2, generations=2)
    trained = learner.theta(2).copy()
    learner.end_task(2)
    assert learner.full == set() and 2 in learner.residuals
    assert np.allclose(learner.theta(2), trained)  # folded, it keeps what it trained (L s + r)
    again = LPGFTWLearner.from_state(*learner.state_dict())
    assert again.checks == learner.checks and again.full == set()


def test_lpg_ftw_folds_fresh_rollouts_when_it_is_handed_them():
    """fold_rollouts: end_task(t, solved, rollouts) takes the fold's (H, target) from those episodes; handed
    none it folds the task's last session, as before."""
    import copy

    learner = LPGFTWLearner(LPGFTWConfig(k=1, base="cma-es", pg=RICH_PG, zero_shot=False, fold_rollouts=2))
    rng = np.random.default_rng(11)
    for seq in range(learner.searches.constants(2 * RICH.n).lam):
        run, z = from_params(learner.policy_params(1, seq)).draw(rng)
        learner.consume(exploring_episode(1, z, -float(np.sum(run.theta**2)), seq))
    fresh = [
        exploring_episode(1, None, -1.0, 100).model_copy(update={"actions": rng.normal(size=(3, 2))}) for _ in range(2)
    ]
    last, rolled = copy.deepcopy(learner), copy.deepcopy(learner)
    last.end_task(1)
    rolled.end_task(1, True, fresh)
    assert not np.allclose(last.basis.terms[1][2], rolled.basis.terms[1][2])  # another H θ + g (their actions)
    again = copy.deepcopy(learner)
    again.end_task(1, True, [exploring_episode(1, None, 0.0, 0)])  # (the same data as a session gives the same terms)
    same = copy.deepcopy(learner)
    same.last[1] = [(RICH.trajectory_inputs(exploring_episode(1, None, 0.0, 0)), np.zeros((3, 2)), np.r_[0.0, 0, 0])]
    same.end_task(1)
    assert np.allclose(again.basis.terms[1][2], same.basis.terms[1][2])
    with pytest.raises(ValueError, match="fold_rollouts"):
        LPGFTWConfig(fold_rollouts=-1)


def test_lpg_ftw_grows_its_basis_from_no_column_to_k_each_from_a_task_that_trained_it():
    """grow, k = 2: task 1 searches θ = ε (no column yet) and makes column 1; task 2 searches [s; ε] (its
    directions [L, I] A) and makes column 2, task 1's code becoming [1, 0]; task 3 searches its code only.
    Each folded task keeps what it trained until L is solved (from the third task on)."""

    learner = LPGFTWLearner(LPGFTWConfig(k=2, base="cma-es", pg=RICH_PG, zero_shot=False, grow=True))
    rng, seq, d = np.random.default_rng(12), 0, 2 * RICH.n
    shapes = {}
    for task in (1, 2, 3):
        shapes[task] = learner.policy_params(task, seq).noise_basis.shape
        mean, _ = learner._search_mean(task)
        for _ in range(learner.searches.constants(mean.size).lam):
            run, z = from_params(learner.policy_params(task, seq)).draw(rng)
            learner.consume(exploring_episode(task, z, -float(np.sum((run.theta - task) ** 2)), seq))
            seq += 1
        trained = learner.theta(task).copy()
        learner.end_task(task)
        if task < 3:
            assert learner.basis.k == task and np.allclose(learner.theta(task), trained)
    assert shapes == {1: (d, d), 2: (d, 1 + d), 3: (d, 2)}
    assert learner.column == {1: 0, 2: 1} and np.array_equal(learner.codes[1], [1.0, 0.0])
    assert learner.growth == {} and learner.basis.T == 3
    again = LPGFTWLearner.from_state(*learner.state_dict())
    assert again.basis.k == 2 and again.policy_params(3, 0) == learner.policy_params(3, 0)
    with pytest.raises(ValueError, match="grow needs base = cma-es"):
        LPGFTWConfig(grow=True, base="pgpe")
