"""PG-ELLA on the real environment: after tasks that θ_u fails, an unseen such task starts far above θ_u."""

from __future__ import annotations

import numpy as np

from services.agent.curriculum import Curriculum, Stage
from services.agent.evaluation import evaluate, evaluation_seeds
from services.agent.runner import AgentRunner, InProcessLearner
from services.environment.config import EnvConfig
from services.environment.core import RescueEnvCore
from services.environment.lockstep import LockstepEnv
from services.learner.gaussian_pg import PGConfig
from services.learner.pg_ella import PGELLAConfig, PGELLALearner
from services.policies import THETA_USER, GaussianLinearPolicy
from services.world_control.tasks import TaskCatalog

#: Tasks of the skid family (catalog seed 0) where θ_u succeeds on 12-16% of the starts and a slower
#: controller on 98-100% (results/transfer-headroom): three to learn, one held out (θ_u: 10% of 20 starts).
SKID = TaskCatalog(seed=0, family="skid")
TRAIN, HELD_OUT = (6, 10, 11), 25


def test_warm_start_on_an_unseen_task_beats_pi_u_by_30_points():
    """PG-ELLA (PGPE base, from θ_u) learns the three tasks in 60 trajectories each; the held-out task's
    warm start (its exploratory session, one antithetic pair run with the basis's mean policy, encoded
    against L) then beats θ_u by ≥ 30 points on 20 evaluation starts. Seeds 0-2 of this curriculum all
    reach 100% there against θ_u's 10% (measured when the test was written). What this shows is that the
    warm start carries the learned tasks' θ over, not that a basis beats naive transfer: the skid tasks
    share one tuned controller (results/transfer-headroom: the mean tuned θ scores 99% on every task)."""
    learner = PGELLALearner(PGELLAConfig(base="pgpe", k=2, pg=PGConfig(initial="user", batch_size=2)))
    train_env = LockstepEnv(RescueEnvCore(EnvConfig(reward="exit"), SKID.get(TRAIN[0])), "tb0")
    eval_env = LockstepEnv(RescueEnvCore(EnvConfig(), SKID.get(HELD_OUT)), "tb0")
    try:
        curriculum = Curriculum(
            stages=(Stage(tasks=TRAIN, episodes_per_task=60, policy="learned"),),
            default_algorithm="pg-ella",
        )
        AgentRunner(train_env, curriculum, InProcessLearner(learner), lambda i: train_env.set_task(SKID.get(i))).run()
        assert sorted(learner.model.tasks) == list(TRAIN)
        L_before = learner.model.L.copy()

        warm_session = Curriculum(stages=(Stage(tasks=(HELD_OUT,), episodes_per_task=2, policy="learned"),),
                                  default_algorithm="pg-ella")  # fmt: skip
        AgentRunner(train_env, warm_session, InProcessLearner(learner), lambda i: train_env.set_task(SKID.get(i))).run()
        assert np.array_equal(learner.model.L, L_before) and HELD_OUT not in learner.model.tasks  # only encoded

        seeds = evaluation_seeds(20)
        warm = evaluate(eval_env, learner.acting_policy(HELD_OUT).deterministic(), HELD_OUT, seeds)
        pi_u = evaluate(eval_env, GaussianLinearPolicy(THETA_USER), HELD_OUT, seeds)
        assert pi_u.success_rate <= 0.2, pi_u  # the held-out task is one θ_u fails
        assert warm.success_rate >= pi_u.success_rate + 0.3, (warm, pi_u)
    finally:
        train_env.core.close()
        eval_env.core.close()
