"""The oracle of a task family: a tuned θ*_t per task, found by a search whose every episode is counted
(docs/family.md, "How θ* is found").

The search runs the deterministic policy on *tuning* starts (a seed stream neither training nor evaluation
draws) and scores a θ by success first, return second: 100 × success rate + 0.1 × mean return.

1. A structured sweep in the paper's controller form on the `rich` features, v_l = k_v d cos ω + c and
   v_ω = k_ω (ω − b) + u k_v d cos ω, with θ_u among the candidates: first the bearing correction b (the
   bias −k_ω b) at (k_v, k_ω, c, u) = (0.3, 3, 0, 0), then the coupling u at the best b (a worn wheel turns
   the robot in proportion to its speed, so v_ω must lean against v_l), then every (k_v, k_ω, c) of the
   grid at the best (b, u), then b ± `refine` at the best (k_v, k_ω, c); each on `screen_starts` starts.
2. The `finalists` best of the sweep again on `final_starts` starts: the best is x0.
3. CMA-ES (the `cma` package) over all 2 × 10 weights from x0, `popsize` candidates for `generations`
   generations, each on `cma_starts` starts, scored minus `ridge` ‖θ − x0‖² so that a weight moves only
   when moving it pays; its best replaces x0 only if it scores higher on the same starts.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from services.agent.evaluation import TUNING_SEED, Evaluation, evaluate, evaluation_seeds
from services.agent.rollout import Env
from services.features import RICH
from services.policies import GaussianLinearPolicy

_BIAS, _ALONG, _OMEGA = RICH.labels.index("1"), RICH.labels.index("d cos ω"), RICH.labels.index("ω")


@dataclass(frozen=True)
class SearchBudget:
    speeds: tuple[float, ...] = (0.1, 0.2, 0.3, 0.5, 0.8)  # k_v
    turns: tuple[float, ...] = (1.5, 3.0, 5.0)  # k_ω
    creeps: tuple[float, ...] = (0.0, 0.15)  # c, m/s: a speed kept up to the target
    # to ±0.9: a worn wheel adds its own bearing error to offsets of up to 0.6 rad (best b reached -0.65)
    corrections: tuple[float, ...] = tuple(round(0.1 * k, 1) for k in range(-9, 10))  # b, rad
    couplings: tuple[float, ...] = (-2.0, -1.0, -0.5, 0.5, 1.0, 2.0)  # u, rad/m (0 is swept with b)
    refine: float = 0.05  # b ± this at the best (k_v, k_ω)
    screen_starts: int = 2
    # 8 finalists on 10 starts: on 2 screening starts many candidates tie at 100%, and with only 4 finalists
    # on 8 starts a first full run kept slow ones that ran out of time on 14-18% of a short-limit task's
    # held-out starts, where faster ones of the same sweep reached all (tasks 21 and 31 of the family)
    finalists: int = 8
    final_starts: int = 10
    generations: int = 4
    popsize: int = 6
    cma_starts: int = 5
    sigma0: float = 0.1
    ridge: float = 2.0

    @property
    def most_starts(self) -> int:
        return max(self.screen_starts, self.final_starts, self.cma_starts)


@dataclass(frozen=True)
class Tuned:
    theta: np.ndarray  # (2, 10) on the rich features
    structured: np.ndarray  # x0, the best of the structured sweep
    episodes: int  # every episode the search ran
    score: float  # its objective on the tuning starts


def structured_theta(
    speed: float, turn: float, correction: float, creep: float = 0.0, coupling: float = 0.0
) -> np.ndarray:
    """θ of v_l = speed · d cos ω + creep, v_ω = turn · (ω − correction) + coupling · speed · d cos ω on the
    rich features."""
    theta = np.zeros((2, RICH.n))
    theta[0, _ALONG], theta[0, _BIAS], theta[1, _OMEGA], theta[1, _BIAS] = speed, creep, turn, -turn * correction
    theta[1, _ALONG] = coupling * speed
    return theta


def objective(e: Evaluation) -> float:
    return 100.0 * e.success_rate + 0.1 * e.mean_return


class _Scorer:
    def __init__(self, env: Env, task: int, seeds: list[int]):
        self.env, self.task, self.seeds, self.episodes = env, task, seeds, 0

    def __call__(self, theta: np.ndarray, starts: int) -> float:
        self.episodes += starts
        policy = GaussianLinearPolicy(np.asarray(theta).reshape(2, RICH.n), features=RICH.name)
        return objective(evaluate(self.env, policy, self.task, self.seeds[:starts]))


def tune(env: Env, task: int, budget: SearchBudget = SearchBudget(), seed: int = 0) -> Tuned:
    """θ*_t of the task `env` runs now (its index `task`); see the module docstring."""
    import cma  # an experiment's dependency only: `pip install -e .` brings it

    b = budget
    score = _Scorer(env, task, evaluation_seeds(b.most_starts, TUNING_SEED))
    # keys: (k_v, k_ω, b, c, u), the arguments of structured_theta
    swept = {(0.5, 2.0, 0.0, 0.0, 0.0): score(structured_theta(0.5, 2.0, 0.0), b.screen_starts)}  # θ_u
    swept |= {(0.3, 3.0, c, 0.0, 0.0): score(structured_theta(0.3, 3.0, c), b.screen_starts) for c in b.corrections}
    correction = max(swept, key=swept.get)[2]
    for u in b.couplings:
        swept[(0.3, 3.0, correction, 0.0, u)] = score(structured_theta(0.3, 3.0, correction, 0.0, u), b.screen_starts)
    coupling = max(swept, key=swept.get)[4]
    for speed, turn, creep in itertools.product(b.speeds, b.turns, b.creeps):
        key = (speed, turn, correction, creep, coupling)
        if key not in swept:
            swept[key] = score(structured_theta(*key), b.screen_starts)
    speed, turn, _, creep, coupling = max(swept, key=swept.get)
    for c in (correction - b.refine, correction + b.refine) if b.refine else ():
        swept[(speed, turn, c, creep, coupling)] = score(structured_theta(speed, turn, c, creep, coupling),
                                                         b.screen_starts)  # fmt: skip
    finalists = sorted(swept, key=swept.get, reverse=True)[: b.finalists]
    final = {k: score(structured_theta(*k), b.final_starts) for k in finalists}
    x0 = structured_theta(*max(final, key=final.get)).ravel()
    best, best_score = x0, score(x0, b.cma_starts)
    if b.generations > 0:
        es = cma.CMAEvolutionStrategy(x0, b.sigma0, {"popsize": b.popsize, "maxiter": b.generations,
                                                     "verbose": -9, "seed": seed + 1})  # fmt: skip
        while not es.stop():
            xs = es.ask()
            es.tell(xs, [-(score(x, b.cma_starts) - b.ridge * float(np.sum((x - x0) ** 2))) for x in xs])
        candidate = np.asarray(es.result.xbest)
        candidate_score = score(candidate, b.cma_starts)
        if candidate_score > best_score:
            best, best_score = candidate, candidate_score
    return Tuned(best.reshape(2, RICH.n), x0.reshape(2, RICH.n), score.episodes, best_score)
