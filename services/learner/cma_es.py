"""CMA-ES, the covariance matrix adaptation evolution strategy (Hansen, "The CMA Evolution Strategy: A
Tutorial", arXiv:1604.00772, 2016), as the maths of sarl's `cma-es` learner (docs/lifelong.md, "CMA-ES").
Pure numpy; no wire, no learner state beyond one search's.

| symbol | shape  | meaning                                                                       |
|--------|--------|-------------------------------------------------------------------------------|
| m      | (n,)   | the mean searched (vec θ)                                                     |
| σ      | scalar | the step size                                                                  |
| C      | (n, n) | the covariance of the search distribution, C = B D² Bᵀ                       |
| A      | (n, n) | C's square root B D: a candidate is x = m + σ A z, z ~ N(0, I)               |
| y_i    | (n,)   | candidate i's step (x_i − m)/σ = A z_i                                       |
| p_σ    | (n,)   | the conjugate evolution path (step size)                                     |
| p_c    | (n,)   | the evolution path (covariance)                                               |
| λ, μ   | ints   | candidates a generation, and how many of the best recombine (μ = ⌊λ/2⌋)      |
| w_i    | (μ,)   | the recombination weights, μ_eff = 1/Σ w_i²                                  |

A search starts at the task's θ with σ₀ and a diagonal C₀: 1 along the weights of the paper's controller
(v_l on d cos ω, v_ω on ω) and each action's constant, `cma_other_variance` along the rest        (eq. C0)
(docs/lifelong.md, "CMA-ES": on the rescue family's hard kinds a search of all twenty weights at once drowned
the constant correction the tasks need in the others' noise). A generation ranks its λ candidates by return
(the highest first) and then, with ⟨y⟩_w = Σ_{i≤μ} w_i y_{i:λ}:

    m   ← m + c_m σ ⟨y⟩_w                                                          (eq. C1)
    p_σ ← (1 − c_σ) p_σ + √(c_σ (2 − c_σ) μ_eff) C^{-1/2} ⟨y⟩_w                     (eq. C2)
    σ   ← σ exp(c_σ/d_σ (‖p_σ‖ / E‖N(0, I)‖ − 1))                                   (eq. C3)
    p_c ← (1 − c_c) p_c + h_σ √(c_c (2 − c_c) μ_eff) ⟨y⟩_w                          (eq. C4)
    C   ← (1 + c₁ δ(h_σ) − c₁ − c_μ) C + c₁ p_c p_cᵀ + c_μ Σ_{i≤μ} w_i y_{i:λ} y_{i:λ}ᵀ   (eq. C5)

with the tutorial's default constants (`Constants`), positive weights only (no active CMA), and
δ(h_σ) = (1 − h_σ) c_c (2 − c_c). h_σ stalls p_c while ‖p_σ‖ is large, so that a fast rise of σ does not
stretch C along the path as well. Why an evolution strategy here: eq. C3 lets σ grow while successive
steps point the same way, so a task whose solution lies far from the start (the rescue family's bearing
corrections, a bias of several units) is reached in a few dozen generations, where PGPE's σ_p, which grows
by at most 1.5 a session and only after draws that paid, stays near its start.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import ClassVar

import numpy as np

from schemas.messages import PolicyParams, Trajectory
from services.features import N_ACTIONS, FeatureMap
from services.learner import persistence as ps
from services.learner.gaussian_pg import GaussianTasks, PGConfig, consume_continuous
from services.learner.reinforce import discounted_return
from services.policies import GaussianLinearPolicy, ParameterExploringPolicy, gaussian_params


def default_population(n: int) -> int:
    """λ = 4 + ⌊3 ln n⌋, the tutorial's default (12 for n = 20)."""
    return 4 + int(3 * math.log(n))


@dataclass(frozen=True)
class Constants:
    """The strategy's constants for dimension n and population λ (the tutorial's Table 1)."""

    n: int
    lam: int
    weights: np.ndarray  # (μ,), positive, summing to 1
    mu_eff: float
    c_sigma: float
    d_sigma: float
    c_c: float
    c_1: float
    c_mu: float
    c_m: float
    chi_n: float  # E‖N(0, I_n)‖

    @classmethod
    def of(cls, n: int, lam: int) -> Constants:
        if n < 1 or lam < 2:
            raise ValueError(f"CMA-ES needs n >= 1 and a population of at least 2, got n={n}, λ={lam}")
        mu = lam // 2
        raw = math.log((lam + 1) / 2) - np.log(np.arange(1, mu + 1))
        weights = raw / raw.sum()
        mu_eff = float(1.0 / np.sum(weights**2))
        c_sigma = (mu_eff + 2) / (n + mu_eff + 5)
        d_sigma = 1 + 2 * max(0.0, math.sqrt((mu_eff - 1) / (n + 1)) - 1) + c_sigma
        c_c = (4 + mu_eff / n) / (n + 4 + 2 * mu_eff / n)
        c_1 = 2 / ((n + 1.3) ** 2 + mu_eff)
        c_mu = min(1 - c_1, 2 * (mu_eff - 2 + 1 / mu_eff) / ((n + 2) ** 2 + mu_eff))
        chi_n = math.sqrt(n) * (1 - 1 / (4 * n) + 1 / (21 * n**2))
        return cls(n, lam, weights, mu_eff, c_sigma, d_sigma, c_c, c_1, c_mu, 1.0, chi_n)


@dataclass(frozen=True)
class Search:
    """One search's state: m (n,), σ, C (n, n), p_σ, p_c (n,) and the generations taken."""

    mean: np.ndarray
    sigma: float
    cov: np.ndarray
    p_sigma: np.ndarray
    p_c: np.ndarray
    generation: int = 0

    @classmethod
    def start(cls, mean: np.ndarray, sigma: float, variances: np.ndarray | None = None) -> Search:
        """A fresh search at `mean` (any shape: it is flattened) with C₀ = diag(`variances`) (None: I)."""
        m = np.asarray(mean, np.float64).reshape(-1)
        if not (sigma > 0 and math.isfinite(sigma)):
            raise ValueError(f"CMA-ES needs a positive finite σ, got {sigma}")
        n = m.size
        cov = np.eye(n) if variances is None else np.diag(np.asarray(variances, np.float64).reshape(n))
        return cls(m.copy(), float(sigma), cov, np.zeros(n), np.zeros(n))

    @property
    def n(self) -> int:
        return self.mean.size

    def sqrt_cov(self) -> np.ndarray:
        """A = B D, with A Aᵀ = C (the directions an agent's z is mapped through)."""
        eigenvalues, B = np.linalg.eigh(self.cov)
        return B * np.sqrt(np.maximum(eigenvalues, 0.0))

    def inv_sqrt_cov(self) -> np.ndarray:
        """C^{-1/2} = B D⁻¹ Bᵀ."""
        eigenvalues, B = np.linalg.eigh(self.cov)
        return (B / np.sqrt(np.maximum(eigenvalues, 1e-300))) @ B.T


def update(search: Search, steps: np.ndarray, returns: np.ndarray, constants: Constants) -> Search:
    """One generation: `steps` (λ, n) the candidates' y_i = (x_i − m)/σ, `returns` (λ,) their returns, higher
    better. Returns the next search (eqs. C1-C5). ValueError when the shapes do not match the constants."""
    steps, returns = np.asarray(steps, np.float64), np.asarray(returns, np.float64)
    k = constants
    if steps.shape != (k.lam, search.n) or returns.shape != (k.lam,):
        raise ValueError(f"a generation is {k.lam} steps of {search.n} and their returns, got {steps.shape} "
                         f"and {returns.shape}")  # fmt: skip
    best = np.argsort(-returns, kind="stable")[: len(k.weights)]
    y_w = k.weights @ steps[best]
    mean = search.mean + k.c_m * search.sigma * y_w  # eq. C1
    p_sigma = (1 - k.c_sigma) * search.p_sigma + math.sqrt(
        k.c_sigma * (2 - k.c_sigma) * k.mu_eff
    ) * search.inv_sqrt_cov() @ y_w  # eq. C2
    norm = float(np.linalg.norm(p_sigma))
    sigma = search.sigma * math.exp(k.c_sigma / k.d_sigma * (norm / k.chi_n - 1))  # eq. C3
    g = search.generation + 1
    h_sigma = norm / math.sqrt(1 - (1 - k.c_sigma) ** (2 * g)) < (1.4 + 2 / (search.n + 1)) * k.chi_n
    p_c = (1 - k.c_c) * search.p_c + h_sigma * math.sqrt(k.c_c * (2 - k.c_c) * k.mu_eff) * y_w  # eq. C4
    delta = (1 - h_sigma) * k.c_c * (2 - k.c_c)
    rank_mu = (steps[best].T * k.weights) @ steps[best]
    cov = (1 + k.c_1 * delta - k.c_1 - k.c_mu) * search.cov + k.c_1 * np.outer(p_c, p_c) + k.c_mu * rank_mu  # eq. C5
    cov = (cov + cov.T) / 2  # keep it symmetric against rounding
    return replace(search, mean=mean, sigma=sigma, cov=cov, p_sigma=p_sigma, p_c=p_c, generation=g)


class Generation:
    """One task's search and the steps y_i and returns R_i of its generation in progress."""

    def __init__(self, search: Search):
        self.search = search
        self.root = search.sqrt_cov()  # A of this generation: what the agent's z went through
        self.steps: list[np.ndarray] = []
        self.returns: list[float] = []

    def add(self, z: np.ndarray | None, ret: float) -> None:
        """An episode at x = m + A z (z ~ N(0, σ² I), as the agent drew it; None: z = 0, the mean): its
        y = A z / σ. ValueError when z does not have n entries."""
        n = self.search.n
        z = np.zeros(n) if z is None else np.asarray(z, np.float64)
        if z.shape != (n,):
            raise ValueError(f"parameter_noise has {z.size} entries, CMA-ES searches {n}")
        self.steps.append(self.root @ z / self.search.sigma)
        self.returns.append(float(ret))


class Searches:
    """Per task a CMA-ES search under `config` (σ₀ `cma_sigma`, λ `cma_population`), of vec θ (C₀ of eq. C0)
    or of another mean its owner searches (LPG-FTW's code s, with C₀ = I), kept for whoever owns the task's
    policy: the `cma-es` learner, or a lifelong learner with base = cma-es. A task's search follows its mean:
    when the owner moved it for another reason (a clone of user episodes, an adoption, a warm or zero-shot
    start, a fold) the next `generation` restarts the search there."""

    def __init__(self, config: PGConfig):
        self.config = config
        self.generations: dict[int, Generation] = {}

    def constants(self, n: int | None = None) -> Constants:
        """The strategy's constants for a search of n numbers (default: vec θ's d)."""
        n = N_ACTIONS * self.config.feature_map.n if n is None else n
        return Constants.of(n, self.config.cma_population or default_population(n))

    def first_variances(self) -> np.ndarray:
        """C₀'s diagonal (2, n) of a search of θ: 1 along the controller's weights and the constants,
        `cma_other_variance` along the rest (eq. C0)."""
        return np.where(self.config.feature_map.controller_mask, 1.0, self.config.cma_other_variance)

    def generation(self, task: int, mean: np.ndarray, variances: np.ndarray | str | None = "theta") -> Generation:
        """The task's generation in progress, a new search at `mean` when it has none or its mean is not `mean`:
        C₀ = diag(`variances`), "theta" for a search of θ (eq. C0), None for I."""
        g = self.generations.get(task)
        if g is None or not np.array_equal(g.search.mean, np.asarray(mean).reshape(-1)):
            first = self.first_variances() if isinstance(variances, str) else variances
            g = self.generations[task] = Generation(Search.start(mean, self.config.cma_sigma, first))
        return g

    def add(self, task: int, mean: np.ndarray, z: np.ndarray | None, ret: float,
            variances: np.ndarray | str | None = "theta") -> bool:  # fmt: skip
        """An episode of the task's search around `mean`; True when its generation is complete."""
        g = self.generation(task, mean, variances)
        g.add(z, ret)
        return len(g.steps) >= self.constants(g.search.n).lam

    def step(self, task: int) -> np.ndarray:
        """The complete generation's update (eqs. C1-C5): the new mean, where the next one searches."""
        g = self.generations[task]
        search = update(g.search, np.array(g.steps), np.array(g.returns), self.constants(g.search.n))
        self.generations[task] = Generation(search)
        return search.mean.copy()

    def exploring(self, task: int, policy: GaussianLinearPolicy) -> ParameterExploringPolicy:
        """`policy` (the task's mean θ) as the agent runs it: m + A z, z ~ N(0, σ² I)."""
        g = self.generation(task, policy.theta)
        return ParameterExploringPolicy(policy, g.search.sigma, g.root)

    def exploring_code(self, task: int, policy: GaussianLinearPolicy, code: np.ndarray, L: np.ndarray,
                       variances: np.ndarray | None = None) -> ParameterExploringPolicy:  # fmt: skip
        """`policy` (θ = L x) searched in x (a code s, or LPG-FTW's [s; ε] with L = [L, I]): the agent runs
        L (x + A z), so its directions are L A."""
        g = self.generation(task, code, variances)
        return ParameterExploringPolicy(policy, g.search.sigma, L @ g.root)

    def restart(self, task: int) -> None:
        self.generations.pop(task, None)

    def state(self, prefix: str = "cma") -> tuple[dict, dict[str, np.ndarray]]:
        """(meta, arrays) of every task's search (its m, σ, C, paths and the generation in progress)."""
        g = self.generations
        meta = {str(t): {"sigma": x.search.sigma, "generation": x.search.generation} for t, x in g.items()}
        parts = {"mean": lambda x: x.search.mean, "cov": lambda x: x.search.cov, "p_sigma": lambda x: x.search.p_sigma,
                 "p_c": lambda x: x.search.p_c, "steps": lambda x: np.array(x.steps).reshape(len(x.steps), x.search.n),
                 "returns": lambda x: np.array(x.returns)}  # fmt: skip
        arrays = {}
        for name, get in parts.items():
            arrays.update(ps.pack_task_arrays(f"{prefix}_{name}", {t: get(x) for t, x in g.items()}))
        return meta, arrays

    @classmethod
    def from_state(cls, config: PGConfig, meta: dict, arrays: dict[str, np.ndarray], prefix: str = "cma") -> Searches:
        """The searches `state` saved (none in a checkpoint from before them)."""
        out = cls(config)
        part = {name: ps.unpack_task_arrays(f"{prefix}_{name}", arrays) for name in
                ("mean", "cov", "p_sigma", "p_c", "steps", "returns")}  # fmt: skip
        for key, scalars in meta.items():
            t = int(key)
            search = Search(part["mean"][t], float(scalars["sigma"]), part["cov"][t], part["p_sigma"][t],
                            part["p_c"][t], int(scalars["generation"]))  # fmt: skip
            generation = Generation(search)
            generation.steps, generation.returns = list(part["steps"][t]), part["returns"][t].tolist()
            out.generations[t] = generation
        return out


class CMAES:
    """Single-task CMA-ES on vec θ: per task one search (`Searches`), started at the task's first θ (θ_u, or
    what `initial`, `transfer`, cloning or an adoption gives it), stepped every λ learned episodes (eqs.
    C1-C5). The published policy is the mean θ = m with the generation's σ and A on the parameter-exploring
    wire (`ParameterExploringPolicy`: the agent runs m + A z, z ~ N(0, σ² I), and sends z back)."""

    name: ClassVar[str] = "cma-es"
    on_policy: ClassVar[bool] = True  # a generation's candidates come from its own (m, σ, C) (core.py)
    default_config: ClassVar[PGConfig] = PGConfig()

    def __init__(self, config: PGConfig | None = None):
        self.config = config or self.default_config
        self.tasks = GaussianTasks(self.config)
        self.searches = Searches(self.config)

    @property
    def feature_map(self) -> FeatureMap:
        return self.config.feature_map

    def observe(self, task: int, inputs: np.ndarray, actions: np.ndarray, rewards: np.ndarray,
                from_user: bool = False, noise: np.ndarray | None = None) -> bool:  # fmt: skip
        """Take one episode (with its z); True when the published policy changed (a generation's end, or a
        user episode cloned into θ, where the search then restarts)."""
        if from_user:
            return self.tasks.observe(task, (inputs, actions, rewards), True, lambda p, b: p)
        policy = self.tasks.policy(task)
        if not self.searches.add(task, policy.theta, noise, discounted_return(rewards, self.config.gamma)):
            return False
        self.tasks.policies[task] = replace(policy, theta=self.searches.step(task).reshape(policy.theta.shape))
        self.tasks.updates[task] = self.tasks.updates.get(task, 0) + 1
        return True

    def consume(self, trajectory: Trajectory) -> list[int]:
        return consume_continuous(self.observe, trajectory, self.feature_map, pgpe=True)

    def policy_params(self, task: int, version: int) -> PolicyParams:
        return gaussian_params(self.name, task, version, self.searches.exploring(task, self.tasks.policy(task)))

    def known_tasks(self) -> list[int]:
        return sorted(self.tasks.policies)

    def buffered_steps(self) -> int:
        return 0  # a generation holds each episode's y and return, not its steps

    def adopt(self, params: PolicyParams) -> bool:
        """Start a task from another PG learner's policy (the search restarts at its θ)."""
        self.searches.restart(params.task_index)
        return self.tasks.adopt(params)

    def state_dict(self) -> tuple[dict, dict[str, np.ndarray]]:
        meta, arrays = self.tasks.state_dict()
        meta["cma"], searches = self.searches.state()
        return meta, {**arrays, **searches}

    @classmethod
    def from_state(cls, meta: dict, arrays: dict[str, np.ndarray]) -> CMAES:
        learner = cls()
        learner.tasks = GaussianTasks.from_state(meta, arrays)
        learner.config = learner.tasks.config
        learner.searches = Searches.from_state(learner.config, meta.get("cma", {}), arrays)
        return learner
