"""The agent's curriculum and action choice, without a network.

A curriculum is a list of stages; each runs `episodes_per_task` episodes on each of its tasks in order.
Which policy acts (`policy`):

- ``learned``: the learner's latest policy for the task (PG: a ~ N(θ φ(s), σ²); Q: greedy);
- ``user``: the user policy π_u (PG: θ_u, or θ cloned from demonstrations; Q: the demonstrated policy);
- ``mix``: PG: the paper's Table 2 schedule, π_u for the first `user_episodes` episodes of each task,
  then learned; Q: the paper's p/q scheme with the p and q the learner publishes.

The episode mode follows the policy: a Q-learning policy runs discrete (F/L/R) episodes, the PG
policies continuous ones; with no policy yet, `default_algorithm` decides.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from schemas.messages import PolicyParams, StepResult
from services.learner.features import N_ACTIONS, N_FEATURES, THETA_USER
from services.learner.q_learning import DemonstrationPolicy, QConfig, QLearning, greedy
from services.learner.reinforce import GaussianPolicy


class Stage(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")
    tasks: tuple[int, ...] = Field(min_length=1, description="task indices, run in order")
    episodes_per_task: int = Field(ge=1, le=1_000_000)
    policy: Literal["learned", "user", "mix"] = "mix"
    user_episodes: int = Field(0, ge=0, description="PG 'mix': episodes following π_u first on each task")


class Curriculum(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")
    stages: tuple[Stage, ...] = Field(min_length=1)
    seed: int = Field(0, ge=0, description="seeds episode starts and policy noise")
    default_algorithm: Literal["q-learning", "reinforce", "pg-ella"] = "pg-ella"
    max_steps: int | None = Field(None, ge=1, description="per-episode step limit override")

    @property
    def total_episodes(self) -> int:
        return sum(len(s.tasks) * s.episodes_per_task for s in self.stages)


def lifelong_paper_curriculum(
    episodes_per_task: int = 30, user_episodes: int = 10, rounds: int = 1, seed: int = 0
) -> Curriculum:
    """The five paper tasks in order, `rounds` times; π_u first on each task (PG-ELLA's default start)."""
    stage = Stage(tasks=(1, 2, 3, 4, 5), episodes_per_task=episodes_per_task, policy="mix", user_episodes=user_episodes)
    return Curriculum(stages=(stage,) * rounds, seed=seed)


@dataclass
class Actor:
    """Chooses the actions of one episode. `act(result)` -> (linear, angular, discrete or None)."""

    mode: Literal["continuous", "discrete"]
    source: Literal["learned", "user", "mix"]
    rng: np.random.Generator
    pg: GaussianPolicy | None = None
    q_table: np.ndarray | None = None
    q_helper: QLearning | None = None
    user: DemonstrationPolicy | None = None

    def act(self, result: StepResult) -> tuple[float, float, int | None]:
        o = result.observation
        if self.mode == "continuous":
            assert self.pg is not None
            a = self.pg.sample(np.array((o.d, o.omega_deg)), self.rng)
            return float(a[0]), float(a[1]), None
        bins = (o.d_bin, o.omega_bin, o.beta_bin, o.zeta_bin)
        assert self.q_helper is not None and self.q_table is not None
        if self.source == "user":
            if self.user is None or self.user.empty:
                raise ValueError("the user policy for Q-learning needs demonstrations (--demos)")
            cols = (0, 1) if self.q_helper.config.kind == "2d" else (0, 2, 3)
            return 0.0, 0.0, self.user.act(tuple(bins[c] for c in cols))
        if self.source == "mix":
            return 0.0, 0.0, self.q_helper.act(-1, bins, self.rng)
        return 0.0, 0.0, greedy(self.q_table[self.q_helper.index(bins)], self.rng)


def make_actor(
    params: PolicyParams | None,
    stage: Stage,
    episode_on_task: int,
    default_algorithm: str,
    rng: np.random.Generator,
    user: DemonstrationPolicy | None = None,
    user_theta: np.ndarray = THETA_USER,
    sigma: tuple[float, float] = (0.15, 0.3),
) -> tuple[Actor, str]:
    """The actor for the next episode and the policy source it represents ("learned", "user", "mix")."""
    algorithm = params.algorithm if params is not None else default_algorithm
    if algorithm == "q-learning":
        kind = (params.state_kind if params is not None else None) or "2d"
        helper = QLearning(
            QConfig(kind=kind, p_random=params.p_random if params else 0.2, q_user=params.q_user if params else 0.0),
            user,
        )
        table = params.q_table if params is not None and params.q_table is not None else helper.table(-1)
        helper.tables[-1] = np.array(table)
        source = stage.policy
        return Actor("discrete", source, rng, q_table=helper.tables[-1], q_helper=helper, user=user), source
    follow_user = stage.policy == "user" or (stage.policy == "mix" and episode_on_task < stage.user_episodes)
    if follow_user or params is None or params.theta is None:  # no learned policy yet: π_u drives
        return Actor("continuous", "user", rng, pg=GaussianPolicy(np.array(user_theta, float), np.array(sigma))), "user"
    theta = np.asarray(params.theta).reshape(N_ACTIONS, N_FEATURES)
    sig = np.asarray(params.sigma) if params.sigma is not None else np.array(sigma)
    return Actor("continuous", "learned", rng, pg=GaussianPolicy(theta, sig)), "learned"
