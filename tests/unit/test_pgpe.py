"""PGPE (services/learner/pgpe.py): the step of a session (eq. P1), the antithetic twins over the wire's
fields, a search that finds a known optimum, the agent's side (one perturbation a whole episode, carried by
the trajectory) and the refusals (a z of the wrong length, a noise basis that does not fit θ)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from pydantic import ValidationError

from sarl.experiments.chains import family_task
from sarl.in_process import make_env
from schemas.codec import decode, encode
from schemas.messages import PolicyParams, Trajectory
from services.agent.rollout import EpisodeTag, rollout
from services.features import RICH
from services.learner import algorithms
from services.learner.core import LEARNING_ERRORS
from services.learner.gaussian_pg import PGConfig
from services.learner.lpg_ftw import LPGFTWLearner
from services.learner.lpg_ftw_basis import LPGFTWConfig
from services.learner.pg_ella import PGELLAConfig, PGELLALearner
from services.learner.pgpe import PGPE, Perturbations, direction, search_size
from services.policies import ParameterExploringPolicy, from_params
from tests.helpers import exploring_episode

RICH_PG = PGConfig(batch_size=2, features=RICH.name, mirror=False, initial="zero")


def test_a_pair_steps_along_its_better_twin():
    z = np.array([1.0, -2.0])
    # one pair: (R₊ − R₋) z / (2 s)
    assert np.allclose(direction(np.array([z, -z]), np.array([3.0, 1.0]), 2.0), (3.0 - 1.0) * z / (2 * 2.0))
    assert np.allclose(direction(np.array([z, -z]), np.array([1.0, 1.0]), 2.0), 0.0)
    p = Perturbations(window=4)
    p.add(1, z, 3.0, 2)
    assert np.array_equal(p.mirror(1), z)  # the twin is asked for
    p.add(1, -z, 1.0, 2)
    assert p.mirror(1) is None
    step = p.step(1, np.array([3.0, 1.0]), alpha=0.5)
    assert np.allclose(step, 0.5 * 2.0 * z / (2 * np.std([3.0, 1.0])))
    p.add(1, z, 3.0, 2)
    p.add(1, -z, 1.0, 2)  # the floor bounds s_R from below: two twins a little apart take a short step
    assert np.allclose(p.step(1, np.array([3.0, 1.0]), alpha=0.5, floor=10.0), 0.5 * 2.0 * z / (2 * 10.0))
    with pytest.raises(ValueError, match="3 entries, the policy searches 2"):
        p.add(1, np.zeros(3), 0.0, 2)


def test_the_learner_asks_for_the_twin_and_finds_the_optimum():
    """A return of −‖θ_run − θ*‖²: the mean walks to θ* through the wire's policies and trajectories."""
    learner = algorithms.make("pgpe", config=replace(RICH_PG, return_floor=0.0))  # (returns of a few units)
    target = np.random.default_rng(1).normal(size=(2, RICH.n))
    rng = np.random.default_rng(2)
    start = np.linalg.norm(learner.tasks.policy(4).theta - target)
    previous = np.zeros(2 * RICH.n)
    for seq in range(400):
        params = learner.policy_params(4, seq)
        policy = from_params(decode(PolicyParams, encode(params)))
        assert isinstance(policy, ParameterExploringPolicy)
        run, z = policy.draw(rng)
        if seq % 2:
            assert np.array_equal(z, -previous)  # the antithetic twin of the episode before
        previous = z
        assert np.allclose(run.theta, policy.theta + z.reshape(policy.theta.shape)) and not run.exploring
        learner.consume(exploring_episode(4, z, -float(np.sum((run.theta - target) ** 2)), seq))
    end = np.linalg.norm(learner.tasks.policy(4).theta - target)
    assert end < 0.25 * start, (start, end)
    # the state, mid-pair included, survives a checkpoint
    learner.consume(exploring_episode(4, rng.normal(size=2 * RICH.n), -1.0, 400))
    again = PGPE.from_state(*learner.state_dict())
    assert again.policy_params(4, 0) == learner.policy_params(4, 0)
    assert again.policy_params(4, 0).noise_mirror is not None


def test_an_episode_runs_one_perturbed_theta_and_carries_it():
    env = make_env(family_task(6))
    learner = algorithms.make("pgpe", config=RICH_PG)
    policy = from_params(learner.policy_params(6, 0))
    t = rollout(env, policy, np.random.default_rng(0), EpisodeTag(task=6), seed=3)
    env.core.close()
    assert t.parameter_noise is not None and t.parameter_noise.shape == (2 * RICH.n,)
    theta = policy.theta + t.parameter_noise.reshape(2, RICH.n)
    inputs = RICH.trajectory_inputs(t)[: t.horizon]
    assert np.allclose(t.actions, (theta @ RICH(inputs).T).T)  # deterministic at θ + z: no action noise
    assert decode(Trajectory, encode(t)).parameter_noise.tolist() == t.parameter_noise.tolist()


def test_an_episode_without_z_moves_nothing_but_the_scale():
    learner = algorithms.make("pgpe", config=RICH_PG)
    before = learner.tasks.policy(2).theta.copy()
    learner.consume(exploring_episode(2, None, 5.0, 0))  # an agent from before PGPE: z = 0
    learner.consume(exploring_episode(2, None, 1.0, 1))
    assert np.array_equal(learner.tasks.policy(2).theta, before)
    assert learner.perturbations.recent[2] == [5.0, 1.0]


def test_wire_refusals_name_the_fields():
    theta = np.zeros((2, RICH.n))
    with pytest.raises(ValidationError, match="noise_basis has 3 rows, theta 20 weights"):
        PolicyParams(algorithm="pgpe", task_index=1, version=0, theta=theta, parameter_sigma=0.3,
                     noise_basis=np.zeros((3, 2)))  # fmt: skip
    with pytest.raises(ValidationError, match=r"noise_mirror has shape \(3,\), expected \(2,\)"):
        PolicyParams(algorithm="pgpe", task_index=1, version=0, theta=theta, parameter_sigma=0.3,
                     noise_basis=np.zeros((20, 2)), noise_mirror=np.zeros(3))  # fmt: skip
    with pytest.raises(ValidationError, match="need theta and a positive parameter_sigma"):
        PolicyParams(algorithm="pgpe", task_index=1, version=0, theta=theta, noise_mirror=np.zeros(20))
    with pytest.raises(ValueError, match="parameter_sigma"):
        PGConfig(parameter_sigma=0.0)


def test_lpg_ftw_searches_a_later_task_in_the_span_of_its_basis():
    config = LPGFTWConfig(k=1, base="pgpe", pg=RICH_PG, zero_shot=False)
    learner, rng = LPGFTWLearner(config), np.random.default_rng(3)
    d = 2 * RICH.n
    for seq in range(4):  # task 1 makes the column: it searches θ
        assert learner.policy_params(1, seq).noise_basis is None
        learner.consume(exploring_episode(1, rng.normal(size=d), float(rng.normal()), seq))
    learner.end_task(1)
    params = learner.policy_params(2, 0)
    assert params.noise_basis.shape == (d, 1)
    assert np.allclose(np.linalg.norm(params.noise_basis), 1.0)  # orthonormal: σ_p means the same step in θ
    with pytest.raises(LEARNING_ERRORS, match="20 entries, the policy searches 1"):
        learner.consume(exploring_episode(2, rng.normal(size=d), 0.0, 4))
    before = learner.theta(2).reshape(-1)
    learner.consume(exploring_episode(2, np.array([0.5]), 2.0, 5))
    learner.consume(exploring_episode(2, np.array([-0.5]), 0.0, 6))
    moved = learner.theta(2).reshape(-1) - before
    assert moved @ params.noise_basis[:, 0] > 0.01  # toward the better twin, θ + B z
    assert np.allclose(moved, (moved @ params.noise_basis[:, 0]) * params.noise_basis[:, 0])  # within span L
    assert np.allclose(learner.theta(2), (learner.basis.L @ learner.codes[2]).reshape(2, -1))


def test_pg_ella_with_pgpe_publishes_explored_policies():
    learner = PGELLALearner(PGELLAConfig(k=1, base="pgpe", pg=RICH_PG))
    rng = np.random.default_rng(4)
    for seq in range(4):
        params = learner.policy_params(1, seq)
        assert params.parameter_sigma == RICH_PG.parameter_sigma
        learner.consume(exploring_episode(1, rng.normal(size=search_size(RICH_PG)), float(seq), seq))
    assert learner.model.T == 1  # its sessions were folded in
    assert PGELLALearner.from_state(*learner.state_dict()).policy_params(1, 0) == learner.policy_params(1, 0)


def test_sigma_p_widens_after_long_draws_that_paid_and_narrows_after_ones_that_cost():
    def after(pair_returns, earlier):
        p = Perturbations(window=20, sigma0=0.3)
        for r in earlier:  # the recent returns set b
            p.recent.setdefault(1, []).append(r)
        z = np.full(4, 0.6)  # ‖z‖²/m = 0.36 > σ_p² = 0.09: a long draw
        p.add(1, z, pair_returns[0], 4)
        p.add(1, -z, pair_returns[1], 4)
        p.step(1, np.array(pair_returns), alpha=0.3, floor=0.0, alpha_sigma=0.1)
        return p.sigma_of(1)

    assert after((10.0, 8.0), [0.0, 1.0]) > 0.3  # the twins beat the recent mean
    assert after((-10.0, -8.0), [0.0, 1.0]) < 0.3
    assert 0.15 <= after((-1e6, -1e6), [0.0, 1.0]) < 0.3  # at most halved a session


def test_lpg_ftw_outside_sigma_perturbs_beyond_the_span_and_steps_the_code_within_it():
    config = LPGFTWConfig(k=1, base="pgpe", pg=RICH_PG, zero_shot=False, outside_sigma=0.5)
    learner, rng = LPGFTWLearner(config), np.random.default_rng(5)
    d = 2 * RICH.n
    for seq in range(4):
        learner.consume(exploring_episode(1, rng.normal(size=d), float(rng.normal()), seq))
    learner.end_task(1)
    params = learner.policy_params(2, 0)
    basis = params.noise_basis
    assert basis.shape == (d, d)
    assert np.allclose(np.linalg.norm(basis, axis=0), np.r_[1.0, np.full(d - 1, 0.5)])
    span = learner.basis.L[:, 0] / np.linalg.norm(learner.basis.L[:, 0])
    assert np.allclose(abs(basis[:, 0] @ span), 1.0) and np.allclose(basis[:, 1:].T @ span, 0.0)
    before = learner.theta(2).reshape(-1)
    z = np.r_[0.5, np.full(d - 1, 0.4)]
    learner.consume(exploring_episode(2, z, 2.0, 4))
    learner.consume(exploring_episode(2, -z, 0.0, 5))
    moved = learner.theta(2).reshape(-1) - before
    assert np.linalg.norm(moved) > 0.01 and np.allclose(moved, (moved @ span) * span)  # the code moved, in span
    with pytest.raises(ValueError, match="outside_sigma"):
        LPGFTWConfig(outside_sigma=1.5)


def test_lpg_ftw_residual_steps_outside_the_span_and_the_task_keeps_it_through_its_fold():
    """θ = L s + r (eq. F6): a step outside L's span moves r; the fold sees the whole θ and turns L toward
    it, and the task's policy after the fold is the one it trained; a checkpoint keeps r."""
    config = LPGFTWConfig(k=1, base="pgpe", pg=RICH_PG, zero_shot=False, outside_sigma=0.5, residual=True)
    learner, rng = LPGFTWLearner(config), np.random.default_rng(5)
    d = 2 * RICH.n
    for seq in range(4):
        learner.consume(exploring_episode(1, rng.normal(size=d), float(rng.normal()), seq))
    learner.end_task(1)
    span = learner.basis.L[:, 0] / np.linalg.norm(learner.basis.L[:, 0])
    before = learner.theta(2).reshape(-1)
    z = np.r_[0.5, np.full(d - 1, 0.4)]
    for seq in range(4, 8):
        learner.consume(exploring_episode(2, z if seq % 2 == 0 else -z, 2.0 if seq % 2 == 0 else 0.0, seq))
    trained = learner.theta(2).reshape(-1)
    moved = trained - before
    outside = moved - (moved @ span) * span
    assert np.linalg.norm(outside) > 0.01  # (without `residual`, the previous test: in span only)
    assert np.allclose(learner.residuals[2] @ span, 0.0)
    learner.end_task(2)
    new_span = learner.basis.L[:, 0] / np.linalg.norm(learner.basis.L[:, 0])
    assert abs(new_span @ outside) / np.linalg.norm(outside) > abs(span @ outside) / np.linalg.norm(outside) + 1e-3
    assert np.allclose(learner.theta(2).reshape(-1), trained)  # Update = Tune for the task folded
    restored = LPGFTWLearner.from_state(*learner.state_dict())
    assert np.array_equal(restored.theta(2), learner.theta(2))
    with pytest.raises(ValueError, match="residual needs base = pgpe and outside_sigma > 0"):
        LPGFTWConfig(base="pgpe", residual=True)


def test_a_zero_shot_query_after_a_tasks_first_episode_asks_for_its_twin():
    """The chains and the agents ask with the descriptor every time: once the task has had an episode, the
    answer is its own policy (the twin to run), not a fresh zero-shot start."""
    from schemas.messages import DESCRIPTOR_FIELDS

    config = LPGFTWConfig(k=1, base="pgpe", pg=RICH_PG)
    learner, rng = LPGFTWLearner(config), np.random.default_rng(7)
    descriptor = tuple(rng.normal(size=len(DESCRIPTOR_FIELDS)))
    for seq in range(4):
        learner.consume(exploring_episode(1, rng.normal(size=2 * RICH.n), float(seq), seq))
    learner.end_task(1)
    first = learner.zero_shot_params(2, 0, descriptor)
    assert first.noise_mirror is None and first.noise_basis.shape == (2 * RICH.n, 1)
    z = np.array([0.3])
    learner.consume(exploring_episode(2, z, 1.0, 4).model_copy(update={"task_descriptor": descriptor}))
    assert np.array_equal(learner.zero_shot_params(2, 0, descriptor).noise_mirror, z)
