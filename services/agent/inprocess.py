"""An in-process curriculum for the PG learners: the paper's schedule on one task, no network.

`follow_schedule` runs `n_user` episodes with the user policy π_u (θ_u plus exploration noise), then
`n_learned` with the learner's acting policy, feeding every episode to the learner. The agent service
runs the same schedule over zenoh; tests and `sarl bench learn` use this one.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from services.agent.rollout import EpisodeRecord, run_continuous
from services.environment.core import RescueEnvCore
from services.learner.features import THETA_USER
from services.learner.reinforce import GaussianPolicy


class PGLearner(Protocol):
    def acting_policy(self, task: int) -> GaussianPolicy: ...
    def observe(
        self, task: int, states: np.ndarray, actions: np.ndarray, rewards: np.ndarray, from_user: bool = False
    ) -> bool: ...


def follow_schedule(
    learner: PGLearner,
    core: RescueEnvCore,
    task: int,
    n_user: int,
    n_learned: int,
    rng: np.random.Generator,
    env_rng: np.random.Generator,
    sigma: tuple[float, float] = (0.15, 0.3),
) -> list[EpisodeRecord]:
    user = GaussianPolicy(THETA_USER, np.array(sigma))
    records = []
    for i in range(n_user + n_learned):
        from_user = i < n_user
        policy = user if from_user else learner.acting_policy(task)
        r = run_continuous(core, lambda s, p=policy: p.sample(s, rng), env_rng, task)
        learner.observe(task, r.states, r.actions, r.rewards, from_user=from_user)
        records.append(r)
    return records


def evaluate(
    theta: np.ndarray, core: RescueEnvCore, task: int, episodes: int, env_rng: np.random.Generator
) -> tuple[float, float, float]:
    """(success rate, mean return, mean steps) of the deterministic policy a = θ φ(s)."""
    policy = GaussianPolicy(np.asarray(theta), np.ones(2))
    rs = [run_continuous(core, policy.mean, env_rng, task) for _ in range(episodes)]
    return (
        float(np.mean([r.success for r in rs])),
        float(np.mean([r.total_reward for r in rs])),
        float(np.mean([r.steps for r in rs])),
    )
