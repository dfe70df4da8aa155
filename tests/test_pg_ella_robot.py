"""PG-ELLA on the real environment: after a few tasks, an unseen task starts clearly above θ = 0."""

from __future__ import annotations

import numpy as np

from services.agent.inprocess import evaluate, follow_schedule
from services.agent.rollout import run_continuous
from services.environment.config import EnvConfig
from services.environment.core import RescueEnvCore
from services.learner.pg_ella_learner import PGELLALearner
from services.world_control.tasks import paper_task


def test_warm_start_on_an_unseen_task_beats_theta_zero():
    core = RescueEnvCore(EnvConfig(), paper_task(1))
    learner = PGELLALearner()
    rng, env_rng = np.random.default_rng(0), np.random.default_rng(1)
    try:
        for task in (1, 3, 4):
            core.set_task(paper_task(task))
            follow_schedule(learner, core, task, n_user=10, n_learned=40, rng=rng, env_rng=env_rng)
        assert learner.model.T == 3
        L_before = learner.model.L.copy()

        core.set_task(paper_task(5))  # never seen: (0.2, 0.2)
        explore = learner.acting_policy(5)
        batch = []
        for _ in range(20):
            r = run_continuous(core, lambda s: explore.sample(s, rng), env_rng, 5)
            batch.append((r.states, r.actions, r.rewards))
        theta0 = learner.warm_start(batch)
        assert np.array_equal(learner.model.L, L_before)  # encoding the new task did not touch L

        warm = evaluate(theta0, core, 5, 20, np.random.default_rng(2))
        zero = evaluate(np.zeros((2, 3)), core, 5, 20, np.random.default_rng(2))
    finally:
        core.close()
    assert zero[0] == 0.0 and zero[1] == 0.0  # θ = 0 stands still: never reaches, never pays
    assert warm[0] >= 0.8 and warm[1] > 50.0, warm
