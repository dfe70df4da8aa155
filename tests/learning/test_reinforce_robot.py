"""REINFORCE on the robot through the agent loop: the paper's schedule (π_u cloned, then learned episodes)."""

from __future__ import annotations

import numpy as np

from services.agent.curriculum import Curriculum, Stage
from services.agent.evaluation import evaluate, evaluation_seeds
from services.agent.runner import AgentRunner, InProcessLearner
from services.learner.reinforce import Reinforce
from services.policies import THETA_USER, GaussianLinearPolicy
from services.world_control.tasks import paper_task


def test_the_paper_schedule_clones_pi_u_then_steps_theta_through_the_agent_loop(env):
    """Paper task 3, (10, 0.1), with the Table 2 schedule: 20 episodes following π_u are cloned into θ,
    then every `batch_size` (10) learned episodes make one REINFORCE step. The episodes run through the
    agent's own loop and reach the learner through `consume`, as in the service; the θ they end at does
    better than θ_u on 20 held-out evaluation starts (deterministic policies; how far, over seeds and
    budgets, `sarl bench learning` measures)."""
    learner = Reinforce()
    curriculum = Curriculum(
        stages=(Stage(tasks=(3,), episodes_per_task=80, policy="mix", user_episodes=20),),
        default_algorithm="reinforce",
    )
    trajectories, thetas = [], []

    class RecordingLearner(InProcessLearner):  # θ after every trajectory it takes
        def send(self, t):
            trajectories.append(t)
            learner.consume(t)
            thetas.append(learner.policy(3).theta.copy())

    runner = AgentRunner(env, curriculum, RecordingLearner(learner), lambda i: env.set_task(paper_task(i)))
    assert runner.run() == 80
    sources = [t.policy_source for t in trajectories]
    assert sources == ["user"] * 20 + ["learned"] * 60
    assert np.allclose(thetas[19], THETA_USER, atol=0.05)  # π_u cloned from its own noisy episodes
    assert learner.tasks.updates[3] == 60 // learner.config.batch_size and not np.allclose(thetas[-1], thetas[19])
    moved = [i for i in range(20, 80) if not np.array_equal(thetas[i], thetas[i - 1])]
    assert moved == list(range(29, 80, learner.config.batch_size))  # θ moves once per full batch
    seeds = evaluation_seeds(20)
    before, after = (evaluate(env, GaussianLinearPolicy(theta), 3, seeds) for theta in (THETA_USER, thetas[-1]))
    assert before.success_rate <= 0.2  # π_u skids out on (10, 0.1) ...
    assert after.success_rate >= before.success_rate + 0.25  # ... and six REINFORCE steps already help
    assert after.mean_return >= before.mean_return + 20, (before, after)
