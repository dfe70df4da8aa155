"""Demonstration files: the user's teleoperated episodes (paper §5.1.1), read by both user policies.

A file is one msgpack array of `Demonstration` maps (schemas.codec.encode_many), written atomically.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from schemas.codec import CodecError, decode_many, encode_many
from schemas.messages import Demonstration


def save_demonstrations(path: str | os.PathLike, demos: list[Demonstration]) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(encode_many(demos))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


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
