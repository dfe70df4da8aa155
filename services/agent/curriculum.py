"""The agent's curriculum and action choice, without a network.

A curriculum is a list of stages; each runs `episodes_per_task` episodes on each of its tasks in order. A
stage with a `criterion` trains each task to criterion instead: its deterministic policy is checked on
`check_starts` starts of their own (`evaluation.check_seeds`) before its first episode and every
`check_every` after, and the task stops at the first check that succeeds on at least that share of them,
or at `episodes_per_task` (the cap). Check episodes are evaluation episodes (phase "check"): the learner
hears them, tagged, to judge the task as the agent does, and never learns from them (schemas CheckTag).
Which policy acts (`policy`):

- ``learned``: the learner's latest policy for the task (PG: a ~ N(θ φ(s), σ²); Q: greedy);
- ``user``: the user policy π_u (PG: θ_u, or θ cloned from demonstrations; Q: the demonstrated policy);
- ``mix``: PG: the paper's Table 2 schedule, π_u for the first `user_episodes` episodes of each task,
  then learned; Q: the paper's p/q scheme with the p and q the learner publishes.

The episode mode follows the policy: a Q-learning policy runs discrete (F/L/R) episodes, the PG
policies continuous ones; with no policy yet, `default_algorithm` decides.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from schemas.messages import Algorithm, PolicyParams
from services.demonstrations import load_demonstrations, user_policies
from services.options import ConfigError
from services.policies import (
    SIGMA_DEFAULT,
    THETA_USER,
    DemonstrationPolicy,
    GaussianLinearPolicy,
    GreedyQPolicy,
    Policy,
    PQMixPolicy,
    from_params,
)


class Stage(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")
    tasks: tuple[int, ...] = Field(min_length=1, description="task indices, run in order")
    episodes_per_task: int = Field(ge=1, le=1_000_000)
    policy: Literal["learned", "user", "mix"] = "mix"
    user_episodes: int = Field(0, ge=0, description="PG 'mix': episodes following π_u first on each task")
    evaluate: int = Field(
        0, ge=0, le=1000, description="evaluation starts run deterministically at each task's start and end"
    )
    evaluate_user: bool = Field(
        True, description="with `evaluate`, θ_u too on the same starts when the task does not start from it"
    )
    evaluate_end: bool = Field(True, description="with `evaluate`, the task's end too (False: its start only)")
    criterion: float | None = Field(
        None, gt=0.0, le=1.0, description="train each task to criterion: stop once the policy succeeds on this "
        "share of the check starts (episodes_per_task is then the cap)"
    )  # fmt: skip
    check_every: int = Field(10, ge=1, le=1_000_000, description="with `criterion`: trajectories between checks")
    check_starts: int = Field(10, ge=1, le=1000, description="with `criterion`: starts of each check")
    check_user: bool = Field(
        False, description="with `criterion`: θ_u too on the check starts at the first check (the learner's fallback)"
    )
    fold_rollouts: int = Field(
        0, ge=0, le=1000, description="with `criterion`: fresh rollouts of the trained policy at each task's end, "
        "for the learner's fold"
    )  # fmt: skip
    evaluate_every: int | None = Field(
        None, ge=1, le=1_000_000, description="with `evaluate`: the task's policy every this many trajectories too"
    )

    @model_validator(mode="after")
    def _needs(self) -> Stage:
        """An option that only means something beside another is refused without it, naming both."""
        if self.criterion is None and (self.check_user or self.fold_rollouts):
            raise ValueError("check_user and fold_rollouts need a criterion")
        if self.evaluate_every is not None and not self.evaluate:
            raise ValueError("evaluate_every needs evaluate > 0")
        return self


class Curriculum(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")
    stages: tuple[Stage, ...] = Field(min_length=1)
    seed: int = Field(0, ge=0, description="seeds episode starts and policy noise")
    default_algorithm: Algorithm = "pg-ella"
    max_steps: int | None = Field(None, ge=1, description="per-episode step limit override")

    @property
    def total_episodes(self) -> int:
        """Training episodes (evaluation episodes not counted; under a criterion, at most this many)."""
        return sum(len(s.tasks) * s.episodes_per_task for s in self.stages)

    @property
    def most_evaluation_episodes(self) -> int:
        """An upper bound on the episodes beside training ones: θ_u, start, during and end (where the stage
        has them) on every evaluated task, and every check and fold rollout a stage with a criterion may run."""

        def per_task(s: Stage) -> int:
            rounds = s.episodes_per_task // s.check_every + 1 + s.check_user
            checks = 0 if s.criterion is None else rounds * s.check_starts + s.fold_rollouts
            during = 0 if not s.evaluate_every else (s.episodes_per_task - 1) // s.evaluate_every
            return (1 + s.evaluate_user + s.evaluate_end + during) * s.evaluate + checks

        return sum(per_task(s) * len(s.tasks) for s in self.stages)


#: The default curriculum's episodes per task, and how many of them follow π_u first.
DEFAULT_EPISODES, DEFAULT_USER_EPISODES = 30, 10


def lifelong_paper_curriculum(
    episodes_per_task: int = DEFAULT_EPISODES,
    user_episodes: int = DEFAULT_USER_EPISODES,
    rounds: int = 1,
    seed: int = 0,
) -> Curriculum:
    """The five paper tasks in order, `rounds` times; π_u first on each task (PG-ELLA's default start)."""
    stage = Stage(tasks=(1, 2, 3, 4, 5), episodes_per_task=episodes_per_task, policy="mix", user_episodes=user_episodes)
    return Curriculum(stages=(stage,) * rounds, seed=seed)


@dataclass(frozen=True)
class UserPolicies:
    """The user policy π_u in both forms: θ_u for the PG learners, demonstrations for Q-learning."""

    theta: np.ndarray = field(default_factory=lambda: THETA_USER.copy())
    demonstrations: DemonstrationPolicy | None = None

    def gaussian(self) -> GaussianLinearPolicy:
        return GaussianLinearPolicy(np.array(self.theta, dtype=np.float64), np.array(SIGMA_DEFAULT))

    def discrete(self) -> DemonstrationPolicy:
        if self.demonstrations is None or self.demonstrations.empty:
            raise ValueError("the user policy for Q-learning needs demonstrations (--demos)")
        return self.demonstrations


def load_curriculum(
    path: Path | None, episodes: int = DEFAULT_EPISODES, user_episodes: int = DEFAULT_USER_EPISODES
) -> Curriculum:
    """The curriculum in a JSON file, or the default one (the five paper tasks). ConfigError in one line,
    each wrong field named."""
    if path is None:
        return lifelong_paper_curriculum(episodes, user_episodes)
    try:
        return Curriculum.model_validate(json.loads(Path(path).read_text()))
    except ValidationError as exc:
        wrong = "; ".join(f"{'.'.join(map(str, e['loc'])) or '(top)'}: {e['msg']}" for e in exc.errors())
        raise ConfigError(f"bad curriculum {path}: {wrong}") from None
    except (OSError, ValueError) as exc:
        raise ConfigError(f"bad curriculum {path}: {exc}") from None


def load_user_policies(path: Path | None) -> UserPolicies:
    """θ_u and π_u from a demonstration file (`sarl teleop --record`), or the hand-found θ_u. ConfigError
    naming the file."""
    if path is None:
        return UserPolicies()
    try:
        demonstrations, theta = user_policies(load_demonstrations(path))
    except ValueError as exc:
        raise ConfigError(f"bad demonstrations: {exc}") from None
    return UserPolicies(demonstrations=demonstrations) if theta is None else UserPolicies(theta, demonstrations)


def choose_policy(
    params: PolicyParams | None, stage: Stage, episode_on_task: int, default_algorithm: str, user: UserPolicies
) -> tuple[Policy, str]:
    """The policy for the next episode and the source it stands for ("learned", "user", "mix").

    `params` is the learner's latest policy for the task (None before it has published one). Raises
    ValueError when the parameters do not fit a policy (services.policies.from_params).
    """
    algorithm = params.algorithm if params is not None else default_algorithm
    if algorithm == "q-learning":
        if params is None:  # an empty table, with the learner's default exploration
            table, p, q = GreedyQPolicy.empty(), 0.2, 0.0
        else:
            known = from_params(params)
            table = known.greedy if isinstance(known, PQMixPolicy) else known
            p, q = params.p_random, params.q_user
        assert isinstance(table, GreedyQPolicy)
        if stage.policy == "user":
            return user.discrete(), "user"
        if stage.policy == "mix":
            return PQMixPolicy(table, user.demonstrations, p, q), "mix"
        return table, "learned"
    follow_user = stage.policy == "user" or (stage.policy == "mix" and episode_on_task < stage.user_episodes)
    if follow_user or params is None or params.theta is None:  # no learned policy yet: π_u drives
        return user.gaussian(), "user"
    return from_params(params), "learned"
