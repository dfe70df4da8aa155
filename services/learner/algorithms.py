"""The learners behind one interface, so the learner service can hold, swap and checkpoint any of them.

Every learner class has a `name` (its wire name in `schemas.messages.ALGORITHM_NAMES`) and

    consume(trajectory) -> tasks whose policy changed
    policy_params(task, version) -> PolicyParams to publish (the policy the agent should run)
    known_tasks() -> tasks it holds a policy for
    adopt(params) -> bool: start a task from another learner's policy, if it fits this learner
    state_dict() -> (meta, arrays) / from_state(meta, arrays): full state, bit-exact (persistence.py)

`REGISTRY` is built from the classes and checked against the wire's list of names, so a learner is added
in one place.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar, Protocol

import numpy as np

from schemas.messages import ALGORITHM_NAMES, PolicyParams, Trajectory
from services.learner import persistence as ps
from services.learner.cma_es import CMAES
from services.learner.enac import ENAC
from services.learner.gaussian_pg import refusal
from services.learner.lpg_ftw import LPGFTWLearner
from services.learner.pg_ella import PGELLALearner
from services.learner.pgpe import PGPE
from services.learner.q_learning import QLearning
from services.learner.reinforce import Reinforce


class Learner(Protocol):
    name: ClassVar[str]

    def consume(self, trajectory: Trajectory) -> list[int]: ...
    def policy_params(self, task: int, version: int) -> PolicyParams: ...
    def known_tasks(self) -> list[int]: ...
    def adopt(self, params: PolicyParams) -> bool: ...
    def state_dict(self) -> tuple[dict, dict[str, np.ndarray]]: ...


_CLASSES = (QLearning, Reinforce, PGELLALearner, ENAC, LPGFTWLearner, PGPE, CMAES)
REGISTRY: dict[str, Any] = {cls.name: cls for cls in _CLASSES}
if tuple(REGISTRY) != ALGORITHM_NAMES:
    raise ImportError(f"learner registry {tuple(REGISTRY)} does not match the wire's {ALGORITHM_NAMES}")


def make(name: str, **kwargs: Any) -> Learner:
    if name not in REGISTRY:
        raise ValueError(f"unknown algorithm {name!r}; one of {', '.join(REGISTRY)}")
    return REGISTRY[name](**kwargs)


def save(learner: Learner, path: str | Path) -> Path:
    """Checkpoint a learner to one file (atomically)."""
    meta, arrays = learner.state_dict()
    return ps.save(path, learner.name, meta, arrays)


def load(path: str | Path) -> Learner:
    """Load a checkpoint of any learner (its kind is read from the file). Raises CheckpointError."""
    kind = ps.kind_of(path)
    if kind not in REGISTRY:
        raise ps.CheckpointError(f"{path}: holds an unknown learner kind {kind!r}")
    meta, arrays = ps.load(path, kind)
    try:
        return REGISTRY[kind].from_state(meta, arrays)
    except (KeyError, TypeError, ValueError) as exc:
        raise ps.CheckpointError(f"{path}: inconsistent {kind} state ({type(exc).__name__}: {exc})") from exc


def carry_over(old: Learner, new: Learner) -> list[str]:
    """Seed `new` from `old` at a swap: every task `old` knows is offered to `new` as a starting policy;
    what fits is taken (PG -> PG: θ and σ; Q-learning and PG do not share a state space). Returns what
    carried over, and why the rest did not, in words."""
    taken, refused = [], {}
    for t in old.known_tasks():
        params = old.policy_params(t, 0)
        if new.adopt(params):
            taken.append(t)
        else:
            fmap = getattr(new, "feature_map", None)
            reason = refusal(params, fmap) if fmap is not None else "Q-learning takes no PG policy"
            refused.setdefault(reason or "refused", []).append(t)
    out = [f"policies of tasks {taken} from {old.name}"] if taken else []
    out += [f"not carried, tasks {tasks}: {reason}" for reason, tasks in refused.items()]
    return out
