"""PG-ELLA on the real environment: after a few tasks, an unseen task starts clearly above θ = 0."""

from __future__ import annotations

import numpy as np

from services.agent.curriculum import Curriculum, Stage
from services.agent.evaluation import evaluate, evaluation_seeds
from services.agent.rollout import EpisodeTag, rollout
from services.agent.runner import AgentRunner, InProcessLearner
from services.learner.pg_ella import PGELLALearner
from services.policies import GaussianLinearPolicy
from services.world_control.tasks import paper_task


def test_warm_start_on_an_unseen_task_beats_theta_zero(env):
    learner = PGELLALearner()
    curriculum = Curriculum(
        stages=(Stage(tasks=(1, 3, 4), episodes_per_task=50, policy="mix", user_episodes=10),),
        default_algorithm="pg-ella",
    )
    runner = AgentRunner(env, curriculum, InProcessLearner(learner), lambda i: env.set_task(paper_task(i)))
    runner.run()
    assert learner.model.T == 3
    L_before = learner.model.L.copy()

    env.set_task(paper_task(5))  # never seen: (0.2, 0.2)
    explore = learner.acting_policy(5)
    rng = np.random.default_rng(0)
    batch = []
    for i in range(20):
        t = rollout(env, explore, rng, EpisodeTag(episode=i, task=5), seed=1000 + i)
        batch.append((t.states, t.actions, t.rewards))
    theta0 = learner.warm_start(batch)
    assert np.array_equal(learner.model.L, L_before)  # encoding the new task did not touch L

    seeds = evaluation_seeds(20)
    warm = evaluate(env, GaussianLinearPolicy(theta0), 5, seeds)
    zero = evaluate(env, GaussianLinearPolicy(np.zeros((2, 2))), 5, seeds)
    assert zero.success_rate == 0.0 and zero.mean_return == 0.0  # θ = 0 stands still: never reaches, never pays
    assert warm.success_rate >= 0.8 and warm.mean_return > 50.0, warm
