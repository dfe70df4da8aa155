"""One small interface over the three learners, so the learner service can hold and swap any of them.

    consume(trajectory) -> tasks whose policy changed
    policy_params(task, version) -> PolicyParams to publish
    save(path) / load(path)        full state, bit-exact (persistence.py)

A Trajectory that followed the user policy (`policy_source == "user"`) feeds the user-policy start of
the PG learners; Q-learning learns from every trajectory (it is off-policy).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Protocol

from schemas.messages import PolicyParams, Trajectory
from services.learner import persistence as ps
from services.learner.features import FEATURES_NAME
from services.learner.pg_ella import TaskModel
from services.learner.pg_ella_learner import PGELLAConfig, PGELLALearner
from services.learner.q_learning import DemonstrationPolicy, QConfig, QLearning
from services.learner.reinforce import CloningStats, GaussianPolicy, Reinforce, ReinforceConfig

ALGORITHMS = ("q-learning", "reinforce", "pg-ella")


class Algorithm(Protocol):
    name: str

    def consume(self, trajectory: Trajectory) -> list[int]: ...
    def policy_params(self, task: int, version: int) -> PolicyParams: ...
    def save(self, path: str | Path) -> Path: ...


def _config_meta(config: Any) -> dict:
    return json_safe(dataclasses.asdict(config))


def json_safe(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    return value


# ------------------------------------------------------------------------------------ Q-learning


class QLearningAlgorithm:
    name = "q-learning"

    def __init__(self, config: QConfig | None = None, user: DemonstrationPolicy | None = None):
        self.core = QLearning(config, user)

    def consume(self, trajectory: Trajectory) -> list[int]:
        if trajectory.mode != "discrete":
            return []  # continuous episodes have no F/L/R actions to learn from
        self.core.observe(
            trajectory.task_index,
            trajectory.discrete_states,
            trajectory.action_indices,
            trajectory.rewards,
            trajectory.terminated,
        )
        return [trajectory.task_index]

    def policy_params(self, task: int, version: int) -> PolicyParams:
        return PolicyParams(
            algorithm="q-learning",
            task_index=task,
            version=version,
            q_table=self.core.table(task),
            state_kind=self.core.config.kind,
            p_random=self.core.p,
            q_user=self.core.q,
        )  # type: ignore[arg-type]

    def save(self, path: str | Path) -> Path:
        c = self.core
        arrays = ps.pack_task_arrays("table", c.tables)
        if c.user is not None:
            arrays["user_counts"] = c.user.counts
        meta = {"config": _config_meta(c.config), "episodes": c.episodes, "p": c.p, "q": c.q}
        return ps.save(path, self.name, meta, arrays)

    @classmethod
    def load(cls, path: str | Path) -> QLearningAlgorithm:
        meta, arrays = ps.load(path, cls.name)
        config = QConfig(**meta["config"])
        user = None
        if "user_counts" in arrays:
            user = DemonstrationPolicy(config.kind, config.distance_bins)
            if arrays["user_counts"].shape != user.counts.shape:
                raise ps.CheckpointError(f"{path}: user_counts shape does not match the Q configuration")
            user.counts = arrays["user_counts"].copy()
        algo = cls(config, user)
        algo.core.tables = ps.unpack_task_arrays("table", arrays)
        algo.core.episodes, algo.core.p, algo.core.q = meta["episodes"], meta["p"], meta["q"]
        return algo


# ------------------------------------------------------------------------------------- REINFORCE


def _pg_params(name: str, task: int, version: int, policy: GaussianPolicy) -> PolicyParams:
    return PolicyParams(
        algorithm=name,
        task_index=task,
        version=version,
        features=FEATURES_NAME,  # type: ignore[arg-type]
        theta=policy.theta,
        sigma=policy.sigma,
    )


def _consume_pg(core: Reinforce | PGELLALearner, trajectory: Trajectory) -> list[int]:
    """Feed a continuous episode to a PG learner; user episodes go to its cloning start."""
    if trajectory.mode != "continuous":
        return []  # F/L/R episodes carry no Gaussian-policy actions
    changed = core.observe(
        trajectory.task_index,
        trajectory.states,
        trajectory.actions,
        trajectory.rewards,
        from_user=trajectory.policy_source == "user",
    )
    return [trajectory.task_index] if changed else []


def _pack_cloning(stats: dict[int, CloningStats]) -> dict:
    return {
        **ps.pack_task_arrays("user_gram", {t: v.gram for t, v in stats.items()}),
        **ps.pack_task_arrays("user_cross", {t: v.cross for t, v in stats.items()}),
    }


def _unpack_cloning(arrays: dict) -> dict[int, CloningStats]:
    grams, crosses = ps.unpack_task_arrays("user_gram", arrays), ps.unpack_task_arrays("user_cross", arrays)
    return {t: CloningStats(grams[t], crosses[t]) for t in grams}


def _reinforce_config(meta: dict) -> ReinforceConfig:
    return ReinforceConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in meta.items()})


class ReinforceAlgorithm:
    name = "reinforce"

    def __init__(self, config: ReinforceConfig | None = None):
        self.core = Reinforce(config)

    def consume(self, trajectory: Trajectory) -> list[int]:
        return _consume_pg(self.core, trajectory)

    def policy_params(self, task: int, version: int) -> PolicyParams:
        return _pg_params(self.name, task, version, self.core.acting_policy(task))

    def save(self, path: str | Path) -> Path:
        c = self.core
        arrays = {
            **ps.pack_task_arrays("theta", {t: p.theta for t, p in c.policies.items()}),
            **ps.pack_task_arrays("sigma", {t: p.sigma for t, p in c.policies.items()}),
            **ps.pack_episode_lists("batch", c.batches),
            **_pack_cloning(c.user_data),
        }
        meta = {"config": _config_meta(c.config), "updates": {str(t): n for t, n in c.updates.items()}}
        return ps.save(path, self.name, meta, arrays)

    @classmethod
    def load(cls, path: str | Path) -> ReinforceAlgorithm:
        meta, arrays = ps.load(path, cls.name)
        algo = cls(_reinforce_config(meta["config"]))
        thetas, sigmas = ps.unpack_task_arrays("theta", arrays), ps.unpack_task_arrays("sigma", arrays)
        algo.core.policies = {t: GaussianPolicy(thetas[t], sigmas[t]) for t in thetas}
        algo.core.batches = ps.unpack_episode_lists("batch", arrays, 3)
        algo.core.user_data = _unpack_cloning(arrays)
        algo.core.updates = {int(t): n for t, n in meta["updates"].items()}
        return algo


# --------------------------------------------------------------------------------------- PG-ELLA


class PGELLAAlgorithm:
    name = "pg-ella"

    def __init__(self, config: PGELLAConfig | None = None):
        self.core = PGELLALearner(config)

    def consume(self, trajectory: Trajectory) -> list[int]:
        return _consume_pg(self.core, trajectory)

    def policy_params(self, task: int, version: int) -> PolicyParams:
        return _pg_params(self.name, task, version, self.core.acting_policy(task))

    def save(self, path: str | Path) -> Path:
        c, m = self.core, self.core.model
        arrays = {
            "L": m.L,
            "A": m.A,
            "b": m.b,
            **ps.pack_task_arrays("model_alpha", {t: v.alpha for t, v in m.tasks.items()}),
            **ps.pack_task_arrays("model_hessian", {t: v.hessian for t, v in m.tasks.items()}),
            **ps.pack_task_arrays("model_s", {t: v.s for t, v in m.tasks.items()}),
            **ps.pack_task_arrays("alpha", c.alpha),
            **ps.pack_task_arrays("sigma", c.sigma),
            **ps.pack_episode_lists("session", c.sessions),
            **_pack_cloning(c.user_data),
        }
        config = dataclasses.asdict(c.config)
        meta = {"config": json_safe(config), "warm_started": sorted(c.warm_started), "model_order": list(m.tasks)}
        return ps.save(path, self.name, meta, arrays)

    @classmethod
    def load(cls, path: str | Path) -> PGELLAAlgorithm:
        meta, arrays = ps.load(path, cls.name)
        cfg = dict(meta["config"])
        cfg["reinforce"] = _reinforce_config(cfg["reinforce"])
        algo = cls(PGELLAConfig(**cfg))
        c, m = algo.core, algo.core.model
        if arrays["L"].shape != (m.d, m.k):
            raise ps.CheckpointError(f"{path}: L has shape {arrays['L'].shape}, expected {(m.d, m.k)}")
        m.L, m.A, m.b = arrays["L"].copy(), arrays["A"].copy(), arrays["b"].copy()
        alphas = ps.unpack_task_arrays("model_alpha", arrays)
        hessians, codes = ps.unpack_task_arrays("model_hessian", arrays), ps.unpack_task_arrays("model_s", arrays)
        m.tasks = {t: TaskModel(alphas[t], hessians[t], codes[t]) for t in meta["model_order"]}
        c.alpha, c.sigma = ps.unpack_task_arrays("alpha", arrays), ps.unpack_task_arrays("sigma", arrays)
        c.sessions = ps.unpack_episode_lists("session", arrays, 3)
        c.user_data = _unpack_cloning(arrays)
        c.warm_started = set(meta["warm_started"])
        return algo


# ------------------------------------------------------------------------------------ carry-over


def carry_over(old: Algorithm, new: Algorithm) -> list[str]:
    """Seed `new` from `old` at a swap; returns what carried over, in words.

    PG -> PG: every task's acting policy (θ, σ) becomes the new learner's starting policy for that task
    (REINFORCE's θ; PG-ELLA's exploration policy α⁽ᵗ⁾, which its next session folds into L).
    Q-learning <-> PG: the state spaces differ, so nothing algorithm-specific carries over.
    """
    if isinstance(old, ReinforceAlgorithm | PGELLAAlgorithm) and isinstance(new, ReinforceAlgorithm | PGELLAAlgorithm):
        policies = {t: old.core.acting_policy(t) for t in _pg_tasks(old)}
        for task, policy in policies.items():
            if isinstance(new, ReinforceAlgorithm):
                new.core.policies[task] = GaussianPolicy(policy.theta.copy(), policy.sigma.copy())
            else:
                new.core.alpha[task] = policy.theta.reshape(-1).copy()
                new.core.sigma[task] = policy.sigma.copy()
                new.core.warm_started.add(task)
        return [f"policies of tasks {sorted(policies)} from {old.name}"] if policies else []
    return []


def _pg_tasks(algo: ReinforceAlgorithm | PGELLAAlgorithm) -> list[int]:
    if isinstance(algo, ReinforceAlgorithm):
        return sorted(algo.core.policies)
    return sorted(set(algo.core.alpha) | set(algo.core.model.tasks))


def known_tasks(algo: Algorithm) -> list[int]:
    """Tasks the algorithm holds a policy for."""
    if isinstance(algo, QLearningAlgorithm):
        return sorted(algo.core.tables)
    return _pg_tasks(algo)  # type: ignore[arg-type]


# -------------------------------------------------------------------------------------- registry

_CLASSES: dict[str, Any] = {
    "q-learning": QLearningAlgorithm,
    "reinforce": ReinforceAlgorithm,
    "pg-ella": PGELLAAlgorithm,
}


def make(name: str, **kwargs: Any) -> Algorithm:
    if name not in _CLASSES:
        raise ValueError(f"unknown algorithm {name!r}; one of {', '.join(ALGORITHMS)}")
    return _CLASSES[name](**kwargs)


def load(path: str | Path) -> Algorithm:
    """Load a checkpoint of any algorithm (its kind is read from the file)."""
    kind = ps.kind_of(path)
    if kind not in _CLASSES:
        raise ps.CheckpointError(f"{path}: holds an unknown learner kind {kind!r}")
    return _CLASSES[kind].load(path)
