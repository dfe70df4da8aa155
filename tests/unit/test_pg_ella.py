"""PG-ELLA's testable properties (docs/pgella.md, "Testable properties"). Pure numpy, no environment."""

from __future__ import annotations

import numpy as np
import pytest

from services.learner.pg_ella_basis import PGELLA, contribution, gaussian_hessian, kkt_violation, lasso, mat, vec


def _spd(rng, d):
    M = rng.normal(size=(d, d))
    return M @ M.T + 0.5 * np.eye(d)


def _model_with_tasks(rng, d=6, k=3, n_tasks=5, mu=1e-2, lam=1e-3):
    model = PGELLA(d, k, mu, lam)
    tasks = [(t, rng.normal(size=d), _spd(rng, d)) for t in range(n_tasks)]
    for t, a, g in tasks:
        model.observe(t, a, g)
    return model, tasks


def test_kronecker_identities_in_fortran_order():
    rng = np.random.default_rng(0)
    d, k = 5, 3
    L, G, s, a = rng.normal(size=(d, k)), _spd(rng, d), rng.normal(size=k), rng.normal(size=d)
    assert np.allclose(np.kron(np.outer(s, s), G) @ vec(L), vec(G @ L @ np.outer(s, s)))
    assert np.allclose(np.kron(s, G @ a), vec(np.outer(G @ a, s)))
    assert np.array_equal(mat(vec(L), d, k), L)


def test_closed_form_L_zeroes_the_gradient():
    model, _ = _model_with_tasks(np.random.default_rng(1))
    g = model.gradient_of_L()
    assert np.abs(g).max() < 1e-10


def test_one_task_full_basis_no_sparsity_reproduces_alpha():
    rng = np.random.default_rng(2)
    d = 4
    model = PGELLA(d, d, mu=0.0, lam=1e-10)
    model.L = rng.normal(size=(d, d))
    alpha, gamma = rng.normal(size=d), _spd(rng, d)
    s = model.encode(alpha, gamma)
    assert np.allclose(model.L @ s, alpha, atol=1e-8)  # before the L update
    model.observe(7, alpha, gamma)
    assert np.allclose(model.theta(7), alpha, atol=1e-7)  # and after


@pytest.mark.parametrize("seed", range(5))
def test_lasso_meets_its_kkt_conditions(seed):
    rng = np.random.default_rng(seed)
    k = 6
    L, G, a = rng.normal(size=(8, k)), _spd(rng, 8), rng.normal(size=8)
    Q, q = L.T @ G @ L, L.T @ G @ a
    mu = 0.3 * np.abs(2 * q).max()
    s = lasso(Q, q, mu)
    assert kkt_violation(Q, q, mu, s) < 1e-8
    assert 0 < np.count_nonzero(s) < k  # genuinely sparse, genuinely non-trivial
    assert np.all(lasso(Q, q, 2 * np.abs(q).max() * 1.0001) == 0)  # mu >= 2||q||_inf gives s = 0


def test_adding_then_removing_a_task_restores_A_and_b():
    rng = np.random.default_rng(3)
    model, _ = _model_with_tasks(rng)
    A, b, T = model.A.copy(), model.b.copy(), model.T
    model.observe(99, rng.normal(size=6), _spd(rng, 6))
    assert model.T == T + 1
    model.remove(99)
    assert model.T == T and np.allclose(model.A, A, atol=1e-9) and np.allclose(model.b, b, atol=1e-9)


def test_removing_the_last_task_leaves_the_model_as_new():
    rng = np.random.default_rng(5)
    model = PGELLA(6, 2)
    model.observe(1, rng.normal(size=6), _spd(rng, 6))
    assert np.abs(model.L).max() > 0
    model.remove(1)
    assert model.T == 0 and not model.L.any() and not model.A.any() and not model.b.any()
    alpha = rng.normal(size=6)
    model.observe(2, alpha, _spd(rng, 6))  # and learns again from nothing, as a new model would
    fresh = PGELLA(6, 2)
    fresh.observe(2, alpha, model.tasks[2].hessian)
    np.testing.assert_allclose(model.L, fresh.L)


def test_revisit_replaces_and_T_counts_distinct_tasks():
    rng = np.random.default_rng(4)
    model, tasks = _model_with_tasks(rng)
    t, a, g = tasks[2]
    model.observe(t, a + 0.1, g)
    model.observe(t, a, g)
    assert len(tasks) == model.T
    A = sum(contribution(m.s, m.alpha, m.hessian)[0] for m in model.tasks.values())
    b = sum(contribution(m.s, m.alpha, m.hessian)[1] for m in model.tasks.values())
    assert np.allclose(model.A, A, atol=1e-9) and np.allclose(model.b, b, atol=1e-9)  # no duplicate terms


def test_running_sums_are_order_invariant():
    rng = np.random.default_rng(5)
    triples = [(rng.normal(size=3), rng.normal(size=4), _spd(rng, 4)) for _ in range(6)]
    forward = [sum(x) for x in zip(*(contribution(*t) for t in triples), strict=True)]
    backward = [sum(x) for x in zip(*(contribution(*t) for t in reversed(triples)), strict=True)]
    assert all(np.allclose(f, b_) for f, b_ in zip(forward, backward, strict=True))


def test_encode_leaves_the_model_untouched():
    rng = np.random.default_rng(6)
    model, _ = _model_with_tasks(rng)
    L, A, b, T = model.L.copy(), model.A.copy(), model.b.copy(), model.T
    s = model.encode(rng.normal(size=6), _spd(rng, 6))
    assert s.shape == (3,)
    assert np.array_equal(model.L, L) and np.array_equal(model.A, A) and np.array_equal(model.b, b)
    assert model.T == T


def test_dead_columns_are_found_by_norm_not_sum():
    model = PGELLA(2, 2, mu=0.0, lam=1e-6)
    model.L = np.array([[1.0, 0.0], [-1.0, 0.0]])  # column 0 sums to 0 but is alive; column 1 is dead
    alpha = np.array([0.3, 0.7])
    model._reinit_dead_columns(alpha)
    assert np.array_equal(model.L[:, 0], [1.0, -1.0]) and np.array_equal(model.L[:, 1], alpha)


def test_first_task_seeds_the_basis():
    model = PGELLA(3, 2, mu=0.0, lam=1e-8)
    alpha = np.array([0.5, -1.0, 2.0])
    model.observe(1, alpha, np.eye(3))
    assert np.allclose(model.theta(1), alpha, atol=1e-6)


def test_gaussian_hessian_is_psd_block_diagonal_and_normalized():
    rng = np.random.default_rng(8)
    feats = [rng.normal(size=(int(rng.integers(5, 40)), 3)) for _ in range(10)]
    returns = rng.normal(size=10) * 50  # mixed signs, as with the paper's reward
    G = gaussian_hessian(feats, returns, np.array([0.2, 0.4]))
    assert np.allclose(G, G.T) and np.linalg.eigvalsh(G).min() > 0
    assert np.trace(G) / 6 == pytest.approx(1.0)
    assert np.all(G[:3, 3:] == 0) and np.all(G[3:, :3] == 0)
    # block ratio follows σ⁻²: the v_ω block is (0.2/0.4)² times the v_l block
    assert np.allclose(G[3:, 3:], G[:3, :3] * (0.2 / 0.4) ** 2)


def test_bad_inputs_are_refused():
    model = PGELLA(3, 2)
    with pytest.raises(ValueError, match="alpha must be"):
        model.observe(1, np.zeros(4), np.eye(3))
    with pytest.raises(ValueError, match="finite"):
        model.observe(1, np.array([np.nan, 0, 0]), np.eye(3))
    with pytest.raises(ValueError, match="L must have shape"):
        model.L = np.zeros((2, 2))
    with pytest.raises(KeyError, match="task 5 has not been observed"):
        model.theta(5)


# ------------------------------------------------ the weak points' alternatives (docs/pgella.md)


def test_residual_seeding_opens_a_new_direction_where_alpha_seeding_nearly_copies_the_first_task():
    """Tasks whose α differ by 10-15%: seeding the empty column with α leaves two nearly parallel columns
    (cosine 0.999, a basis of effective rank 1 for any coarse tolerance); seeding with the part of α the
    live column misses leaves them orthogonal. Both reproduce every task."""
    from services.learner.pg_ella_basis import effective_rank

    mask = np.array([1.0, 0.0, 0.0, 1.0])
    alphas = [np.array([0.5, 0, 0, 2.0]), np.array([0.45, 0, 0, 2.3]), np.array([0.4, 0, 0, 2.1])]
    cosines = {}
    for seeding in ("alpha", "residual"):
        model = PGELLA(4, 2, 1e-4, 1e-6, seeding=seeding, mask=mask)
        for t, alpha in enumerate(alphas):
            model.observe(t, alpha, np.eye(4))
        L = model.L
        cosines[seeding] = abs(L[:, 0] @ L[:, 1]) / np.linalg.norm(L[:, 0]) / np.linalg.norm(L[:, 1])
        assert all(np.allclose(model.theta(t), a, atol=1e-3) for t, a in enumerate(alphas))
        assert np.all(L[[1, 2]] == 0.0)  # within the allowed (mirror-symmetric) weights
    assert cosines["alpha"] > 0.99 and cosines["residual"] < 0.01
    assert effective_rank(np.column_stack((alphas[0], alphas[0] * 1.001)), tol=1e-2) == 1
    with pytest.raises(ValueError, match="seeding"):
        PGELLA(4, 2, seeding="random")


def test_unnormalized_hessian_keeps_the_scale_the_normalized_one_removes():
    rng = np.random.default_rng(0)
    features = [rng.normal(size=(20, 2)) for _ in range(5)]
    returns = rng.normal(size=5)
    normalized = gaussian_hessian(features, returns, np.array([0.3, 0.5]))
    raw_small = gaussian_hessian(features, returns, np.array([0.3, 0.5]), normalize=False)
    raw_sharp = gaussian_hessian(features, returns, np.array([0.03, 0.05]), normalize=False)
    assert np.trace(normalized) / 4 == pytest.approx(1.0)
    assert np.trace(raw_sharp) == pytest.approx(100 * np.trace(raw_small))  # σ/10 -> Γ x 100
    assert np.allclose(raw_small / (np.trace(raw_small) / 4), normalized)
