"""Q-learning on the robot: the greedy policy's success rises over a curriculum of the p/q scheme."""

from __future__ import annotations

import numpy as np

from services.agent.curriculum import Curriculum, Stage
from services.agent.runner import AgentRunner, InProcessLearner
from services.learner.q_learning import QConfig, QLearning
from services.world_control.tasks import paper_task


def test_success_rate_rises_on_the_robot(env):
    """p = 0.2, q = 0 (no user policy): the agent's own loop, the learner fed through `consume`."""
    learner = QLearning(QConfig(p_random=0.2, q_user=0.0))
    curriculum = Curriculum(
        stages=(Stage(tasks=(1,), episodes_per_task=100, policy="mix"),), default_algorithm="q-learning"
    )
    trajectories = []

    link = InProcessLearner(learner, keep=True)
    runner = AgentRunner(env, curriculum, link, lambda i: env.set_task(paper_task(i)))
    assert runner.run() == 100
    trajectories = link.sent
    successes = [t.success for t in trajectories]
    assert {t.mode for t in trajectories} == {"discrete"} and learner.episodes == 100
    # seeded: 17% of the first 30 episodes succeed, 47% of the last 30 (and 90% of 140-160 in a longer run)
    assert np.mean(successes[-30:]) > np.mean(successes[:30]) + 0.25
