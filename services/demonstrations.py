"""Demonstration files: the user's teleoperated episodes (paper §5.1.1), and the two user policies
built from them (the Q-learning π_u and the PG learners' θ_u).

A file is one msgpack array of `Demonstration` maps (schemas.codec.encode_many), written atomically.
Teleop writes them (`sarl teleop --record`); the agent reads them (`sarl agent --demos`).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from schemas.codec import CodecError, decode_many, encode_many
from schemas.messages import Demonstration
from services.atomic_files import atomic_write
from services.policies import DemonstrationPolicy, clone_theta


def save_demonstrations(path: str | os.PathLike, demos: list[Demonstration]) -> Path:
    return atomic_write(path, encode_many(demos))


def load_demonstrations(path: str | os.PathLike) -> list[Demonstration]:
    """Raises ValueError naming the file on a missing or malformed file."""
    path = Path(path)
    try:
        return decode_many(Demonstration, path.read_bytes())
    except FileNotFoundError as exc:
        raise ValueError(f"{path}: no such demonstration file") from exc
    except CodecError as exc:
        raise ValueError(f"{path}: {exc}") from exc


def pg_pairs(demos: list[Demonstration]) -> tuple[np.ndarray, np.ndarray]:
    """(states (N, 2), twists (N, 2)) over all demonstrations, for cloning a PG user policy."""
    if not demos:
        return np.zeros((0, 2)), np.zeros((0, 2))
    return np.concatenate([d.states for d in demos]), np.concatenate([d.twists for d in demos])


def user_policies(demos: list[Demonstration], min_pairs: int = 10) -> tuple[DemonstrationPolicy, np.ndarray | None]:
    """(π_u for Q-learning, θ_u cloned for the PG learners or None when under `min_pairs` pairs)."""
    user = DemonstrationPolicy()
    for d in demos:
        user.add(d.discrete_states, d.action_indices)
    states, twists = pg_pairs(demos)
    return user, clone_theta(states, twists) if len(states) >= min_pairs else None
