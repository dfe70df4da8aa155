"""Evaluation: a policy's deterministic version on fixed, seeded starts that training never draws.

Training episodes draw their starts from the curriculum's generator; evaluation starts come from
`evaluation_seeds`, a separate seed sequence, so a policy is never scored on the starts it learned on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.agent.rollout import Env, EpisodeTag, rollout
from services.policies import Policy

#: Seed of the evaluation starts; training uses the curriculum's seed, a different stream.
EVALUATION_SEED = 2014


def evaluation_seeds(n: int, seed: int = EVALUATION_SEED) -> list[int]:
    """`n` episode seeds for evaluation starts, the same for every policy and task."""
    return [int(s) for s in np.random.default_rng(np.random.SeedSequence([seed, n])).integers(2**62, size=n)]


@dataclass(frozen=True)
class Evaluation:
    success_rate: float
    mean_return: float
    mean_steps: float
    episodes: int


def evaluate(env: Env, policy: Policy, task: int, seeds: list[int]) -> Evaluation:
    """Run `policy.deterministic()` once from each seed's start on the task the env currently runs."""
    deterministic = policy.deterministic()
    rng = np.random.default_rng(0)  # unused by deterministic policies; rollout wants one
    trajs = [
        rollout(env, deterministic, rng, EpisodeTag(episode=i, task=task, source="learned"), s)
        for i, s in enumerate(seeds)
    ]
    return Evaluation(
        success_rate=float(np.mean([t.success for t in trajs])),
        mean_return=float(np.mean([t.rewards.sum() for t in trajs])),
        mean_steps=float(np.mean([t.horizon for t in trajs])),
        episodes=len(trajs),
    )
