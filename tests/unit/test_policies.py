"""The policy classes: acting from PolicyParams, deterministic versions, refusal of parameters that do
not fit, and behaviour cloning."""

from __future__ import annotations

import math

import numpy as np
import pytest

from schemas.messages import PolicyParams
from services.policies import (
    SIGMA_DEFAULT,
    THETA_USER,
    CloningStats,
    DemonstrationPolicy,
    GaussianLinearPolicy,
    GreedyQPolicy,
    PQMixPolicy,
    ProportionalController,
    clone_theta,
    from_params,
    gaussian_params,
    phi,
    q_row,
    q_rows,
)
from tests.helpers import observation


def test_gaussian_from_params_acts_with_theta_and_its_mean_when_deterministic():
    params = gaussian_params("reinforce", 3, 7, GaussianLinearPolicy(THETA_USER.copy(), np.array([0.2, 0.4])))
    policy = from_params(params)
    assert isinstance(policy, GaussianLinearPolicy) and policy.mode == "continuous"
    obs = observation(2.0, 30.0)
    mean = THETA_USER @ phi(np.array([obs.d, obs.omega_deg]))
    a = [policy.act(obs, np.random.default_rng(1)) for _ in range(2)]
    assert a[0] == a[1]  # same seed, same sample
    assert a[0].linear != pytest.approx(mean[0])  # it explores
    det = policy.deterministic().act(obs, np.random.default_rng(1))
    assert (det.linear, det.angular) == pytest.approx(tuple(mean)) and det.discrete is None
    samples = np.array([policy.act(obs, np.random.default_rng(s))[:2] for s in range(4000)])
    assert samples.std(axis=0) == pytest.approx([0.2, 0.4], rel=0.05)


@pytest.mark.parametrize(
    ("theta", "sigma", "features", "match"),
    [
        (np.zeros((2, 1)), None, "dcos-omega", "theta of shape"),
        (np.zeros((2, 2)), [-0.1, 0.3], "dcos-omega", "sigma"),
        (np.zeros((2, 2)), [0.1, 0.3, 0.2], "dcos-omega", "sigma"),
        (np.zeros((2, 2)), None, "some-other-map", "features"),
    ],
)
def test_from_params_refuses_parameters_that_do_not_fit(theta, sigma, features, match):
    params = PolicyParams(algorithm="reinforce", task_index=1, version=0, features=features, theta=theta, sigma=sigma)
    with pytest.raises(ValueError, match=match):
        from_params(params)
    for table in (np.zeros((7, 3)), np.zeros((240, 2)), np.zeros((0, 3))):
        with pytest.raises(ValueError, match="does not fit a 2d state"):
            from_params(PolicyParams(algorithm="q-learning", task_index=1, version=0, q_table=table))
    with pytest.raises(ValueError, match="must carry a q_table"):  # the agent would run a Q stage on it
        from_params(PolicyParams(algorithm="q-learning", task_index=1, version=0, theta=np.zeros((2, 2))))
    with pytest.raises(ValueError, match="must carry theta and no q_table"):
        from_params(PolicyParams(algorithm="reinforce", task_index=1, version=0, q_table=np.zeros((240, 3))))
    with pytest.raises(ValueError, match="neither"):
        from_params(PolicyParams(algorithm="pg-ella", task_index=1, version=0))


def test_q_params_give_the_mix_or_greedy_and_greedy_ties():
    table = np.zeros((8 * 30, 3))
    obs = observation(2.0, 30.0)
    row = q_row((obs.d_bin, obs.omega_bin, obs.beta_bin, obs.zeta_bin), "2d", 8)
    table[row] = [1.0, 5.0, 5.0]  # L and R tie
    mix = from_params(
        PolicyParams(algorithm="q-learning", task_index=1, version=0, q_table=table, p_random=0.2, q_user=0.0)
    )
    greedy = from_params(PolicyParams(algorithm="q-learning", task_index=1, version=0, q_table=table))
    assert isinstance(mix, PQMixPolicy) and isinstance(greedy, GreedyQPolicy) and mix.mode == "discrete"
    rng = np.random.default_rng(0)
    assert {greedy.act(obs, rng).discrete for _ in range(50)} == {1, 2}  # random tie-break
    assert {greedy.deterministic().act(obs, rng).discrete for _ in range(50)} == {1}  # first index
    assert mix.deterministic().act(obs, rng).discrete == 1
    picks = [mix.act(obs, rng).discrete for _ in range(3000)]
    assert picks.count(0) / 3000 == pytest.approx(0.2 / 3, abs=0.02)  # F only from the random 20%
    assert np.array_equal(q_rows(np.array([[obs.d_bin, obs.omega_bin, 0, 0]] * 2), "2d", 8), [row, row])


def test_demonstration_policy_acts_on_the_full_bins_and_checks_its_counts():
    demo = DemonstrationPolicy("3d", distance_bins=8)
    obs = observation(2.0, 30.0)
    demo.add(np.array([[obs.d_bin, 0, obs.beta_bin, obs.zeta_bin]]), np.array([1]))
    assert demo.act(obs, np.random.default_rng(0)).discrete == 1
    with pytest.raises(ValueError, match="counts have shape"):
        DemonstrationPolicy("2d", counts=np.zeros((3, 3, 3)))


def test_proportional_controller():
    obs = observation(2.0, 60.0)
    plain = ProportionalController(k_d=0.8, k_omega=2.0).act(obs, np.random.default_rng(0))
    along = ProportionalController(k_d=0.8, k_omega=2.0, along_heading=True).act(obs, np.random.default_rng(0))
    assert plain.linear == pytest.approx(1.6) and plain.angular == pytest.approx(2.0 * math.radians(60.0))
    assert along.linear == pytest.approx(1.6 * 0.5)


def test_cloning_recovers_a_linear_policy_incrementally():
    rng = np.random.default_rng(1)
    states = np.column_stack([rng.uniform(0, 3, 500), rng.uniform(-180, 180, 500)])
    actions = phi(states) @ THETA_USER.T + 0.01 * rng.standard_normal((500, 2))
    assert np.allclose(clone_theta(states, actions), THETA_USER, atol=0.01)
    stats = CloningStats()
    for chunk in np.array_split(np.arange(500), 7):  # episode by episode, same answer
        stats.add(states[chunk], actions[chunk])
    assert np.allclose(stats.theta(), clone_theta(states, actions))
    assert tuple(GaussianLinearPolicy().sigma) == SIGMA_DEFAULT
