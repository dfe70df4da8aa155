"""Evaluation: a policy's deterministic version on fixed, seeded starts that training never draws.

Training episodes draw their starts from the curriculum's generator; evaluation starts come from
`evaluation_seeds`, a separate seed sequence, so a policy is never scored on the starts it learned on.
A learning figure stands beside the baselines (`baselines`): π_u alone, a random policy and, where it
needs one, the per-task tuned controller of the learners' own policy class (`tuned_controller`, chosen
on tuning starts of a third stream). docs/learning.md has the rules.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.agent.rollout import Env, EpisodeTag, rollout
from services.policies import THETA_USER, GaussianLinearPolicy, Policy, RandomPolicy

#: Seed of the evaluation starts; training uses the curriculum's seed, a different stream.
EVALUATION_SEED = 2014
#: Seed of the starts a tuned controller is chosen on: neither training's nor evaluation's.
TUNING_SEED = 7
#: Seed of the starts a train-to-criterion check runs on (`check_seeds`): neither training's, nor any report's
#: evaluation starts, nor tuning's, so a task that stops on a lucky check is not scored on that luck.
CHECK_SEED = 4242
#: Evaluation starts per task of every learning figure.
EVALUATION_STARTS = 50
#: The tuned controller's grid: θ = [[k_d, 0], [0, k_ω]], i.e. v_l = k_d d cos ω, v_ω = k_ω ω.
#: θ_u's (0.5, 2) is a grid point, so on its tuning starts the tuned controller is never worse than θ_u.
TUNING_GRID: dict[str, tuple[float, ...]] = {"k_d": (0.1, 0.2, 0.35, 0.5), "k_omega": (2.0, 4.0, 7.0)}


def check_seeds(n: int) -> list[int]:
    """`n` episode seeds for a train-to-criterion check (the stream `CHECK_SEED`)."""
    return evaluation_seeds(n, CHECK_SEED)


def evaluation_seeds(n: int, seed: int = EVALUATION_SEED) -> list[int]:
    """`n` episode seeds for evaluation starts, the same for every policy and task."""
    return [int(s) for s in np.random.default_rng(np.random.SeedSequence([seed, n])).integers(2**62, size=n)]


@dataclass(frozen=True)
class Evaluation:
    """One policy on one task's evaluation starts. mean_distance: metres driven per episode."""

    success_rate: float
    mean_return: float
    mean_steps: float
    episodes: int
    mean_distance: float = 0.0


def evaluate(env: Env, policy: Policy, task: int, seeds: list[int]) -> Evaluation:
    """Run `policy.deterministic()` once from each seed's start on the task the env currently runs.
    (A random policy draws its actions from a generator seeded 0: the same figures on every call.)"""
    deterministic = policy.deterministic()
    rng = np.random.default_rng(0)
    trajs = [
        rollout(env, deterministic, rng, EpisodeTag(episode=i, task=task, source="learned"), s)
        for i, s in enumerate(seeds)
    ]
    return Evaluation(
        success_rate=float(np.mean([t.success for t in trajs])),
        mean_return=float(np.mean([t.rewards.sum() for t in trajs])),
        mean_steps=float(np.mean([t.horizon for t in trajs])),
        episodes=len(trajs),
        mean_distance=float(np.mean([t.distance_driven for t in trajs])),
    )


def controller_theta(k_d: float, k_omega: float) -> np.ndarray:
    """θ of v_l = k_d d cos ω, v_ω = k_ω ω in the learners' features φ = (d cos ω, ω)."""
    return np.array([[k_d, 0.0], [0.0, k_omega]])


def tuned_controller(
    env: Env, task: int, n_starts: int = 10, grid: dict[str, tuple[float, ...]] = TUNING_GRID
) -> tuple[np.ndarray, Evaluation]:
    """The best θ of the grid on `n_starts` tuning starts (success first, then return): a per-task
    hand-tuned controller of the learners' own policy class. Returns (θ, its tuning-start figures)."""
    seeds = evaluation_seeds(n_starts, TUNING_SEED)
    scored = []
    for k_d in grid["k_d"]:
        for k_omega in grid["k_omega"]:
            theta = controller_theta(k_d, k_omega)
            e = evaluate(env, GaussianLinearPolicy(theta), task, seeds)
            scored.append(((e.success_rate, e.mean_return), theta, e))
    _, theta, e = max(scored, key=lambda item: item[0])
    return theta, e


def baselines(env: Env, task: int, seeds: list[int], tuned: bool = False) -> dict[str, Evaluation]:
    """π_u, a random policy and (with `tuned`) the tuned controller on the evaluation starts `seeds`."""
    out = {
        "pi_u": evaluate(env, GaussianLinearPolicy(THETA_USER), task, seeds),
        "random": evaluate(env, RandomPolicy(), task, seeds),
    }
    if tuned:
        theta, _ = tuned_controller(env, task)
        out["tuned"] = evaluate(env, GaussianLinearPolicy(theta), task, seeds)
    return out
