"""Checkpoints: a learner's full state to one file and back, bit-exactly, written atomically.

File format: an uncompressed ``.npz`` (a zip of ``.npy`` arrays, no pickles) with one extra entry
``__meta__``: UTF-8 JSON holding the format version, the learner kind, its scalar state and the SHA-256
of every array (name, dtype, shape, bytes). Loading checks all of it; a corrupt, truncated or
mismatched file raises `CheckpointError` naming the problem. Saving goes through
`services.atomic_files.atomic_write`, so an interrupted save leaves the previous checkpoint intact.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import stat
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from schemas.errors import SarlError
from services.atomic_files import atomic_write
from services.policies import CloningStats

FORMAT = "sarl-learner-checkpoint"
VERSION = 1


class CheckpointError(SarlError, ValueError):
    """A checkpoint could not be written or read back."""


def _digest(arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def save(path: str | os.PathLike, kind: str, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> Path:
    """Write a checkpoint atomically; returns the path."""
    path = Path(path)
    if "__meta__" in arrays:
        raise CheckpointError("array name __meta__ is reserved")
    header = {"format": FORMAT, "version": VERSION, "kind": kind, "meta": meta, "sha256": _digest(arrays)}
    try:
        blob = json.dumps(header, sort_keys=True, allow_nan=False).encode()
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"meta of {kind} is not JSON-serializable: {exc}") from exc
    return atomic_write(path, lambda f: np.savez(f, __meta__=np.frombuffer(blob, dtype=np.uint8), **arrays))


def kind_of(path: str | os.PathLike) -> str:
    """The learner kind a checkpoint holds (checks format only; `load` verifies everything)."""
    return str(_read(Path(path))[0].get("kind"))


def _read(path: Path) -> tuple[dict, dict[str, np.ndarray]]:
    try:
        with np.load(path, allow_pickle=False) as z:
            if "__meta__" not in z.files:
                raise CheckpointError(f"{path}: not a sarl checkpoint (no __meta__ entry)")
            header = json.loads(z["__meta__"].tobytes().decode())
            arrays = {name: z[name] for name in z.files if name != "__meta__"}
    except CheckpointError:
        raise
    except FileNotFoundError as exc:
        raise CheckpointError(f"{path}: no such checkpoint") from exc
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, KeyError, UnicodeDecodeError) as exc:
        raise CheckpointError(f"{path}: corrupt or truncated checkpoint ({type(exc).__name__}: {exc})") from exc
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a sarl checkpoint")
    return header, arrays


def load(path: str | os.PathLike, kind: str) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Read a checkpoint of `kind`; returns (meta, arrays). Raises CheckpointError on any problem."""
    path = Path(path)
    header, arrays = _read(path)
    if header.get("version") != VERSION:
        raise CheckpointError(f"{path}: checkpoint version {header.get('version')} is not {VERSION}")
    if header.get("kind") != kind:
        raise CheckpointError(f"{path}: checkpoint holds a {header.get('kind')!r} learner, expected {kind!r}")
    if header.get("sha256") != _digest(arrays):
        raise CheckpointError(f"{path}: checksum mismatch, the arrays are corrupt")
    return header["meta"], arrays


# --------------------------------------------------------------- named checkpoints (learner_control)

#: Where `sarl learner checkpoint --name N` writes, inside the learner's checkpoint directory.
NAMED_DIR = "named"
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")


def named_checkpoint(checkpoint_dir: str | os.PathLike | None, name: str) -> Path:
    """The directory of checkpoint `name`: ``<checkpoint_dir>/named/<name>``, made if new.

    A query may only name a checkpoint, never place it: `name` is one path component of letters, digits,
    '.', '_', '-' (not starting with '.'), so no absolute path and no '..'; neither ``named`` nor the
    checkpoint itself may be a symlink (none is followed), and no parent directory is created outside the
    checkpoint directory, which the operator chose (docs/security.md). Raises CheckpointError naming why.
    """
    if checkpoint_dir is None:
        raise CheckpointError("this learner has no --checkpoint-dir to write named checkpoints into")
    if not isinstance(name, str) or not _NAME.match(name):
        raise CheckpointError(
            f"checkpoint name {name!r} must be 1-64 letters, digits, '.', '_' or '-', not starting with '.' "
            "(a name inside the learner's checkpoint directory, not a path)"
        )
    path = Path(checkpoint_dir)
    for part in (NAMED_DIR, name):
        path = path / part
        try:
            os.mkdir(path, 0o700)
        except FileExistsError:
            info = os.lstat(path)
            if not stat.S_ISDIR(info.st_mode):  # a symlink (to anywhere) or a file: never written through
                raise CheckpointError(f"{path} exists and is not a directory (a symlink is not followed)") from None
        except OSError as exc:
            raise CheckpointError(f"cannot make {path}: {exc.strerror}") from None
    return path


# --------------------------------------------------------------- helpers for per-task containers


def pack_task_arrays(prefix: str, values: dict[int, np.ndarray]) -> dict[str, np.ndarray]:
    return {f"{prefix}/{task}": np.asarray(v) for task, v in values.items()}


def unpack_task_arrays(prefix: str, arrays: dict[str, np.ndarray]) -> dict[int, np.ndarray]:
    head = f"{prefix}/"
    return {
        int(k[len(head) :]): v.copy() for k, v in arrays.items() if k.startswith(head) and "/" not in k[len(head) :]
    }


def pack_episode_lists(prefix: str, values: dict[int, list[tuple[np.ndarray, ...]]]) -> dict[str, np.ndarray]:
    """Per task, a list of tuples of arrays (pending batches) -> flat named arrays."""
    out = {}
    for task, items in values.items():
        for i, item in enumerate(items):
            for j, a in enumerate(item):
                out[f"{prefix}/{task}/{i}/{j}"] = np.asarray(a)
    return out


def unpack_episode_lists(prefix: str, arrays: dict[str, np.ndarray], width: int) -> dict[int, list[tuple]]:
    grouped: dict[int, dict[int, dict[int, np.ndarray]]] = {}
    head = f"{prefix}/"
    for name, a in arrays.items():
        if not name.startswith(head):
            continue
        task, i, j = (int(p) for p in name[len(head) :].split("/"))
        grouped.setdefault(task, {}).setdefault(i, {})[j] = a.copy()
    return {task: [tuple(items[i][j] for j in range(width)) for i in sorted(items)] for task, items in grouped.items()}


def pack_cloning(stats: dict[int, CloningStats]) -> dict[str, np.ndarray]:
    """Per-task behaviour-cloning statistics -> named arrays."""
    return {
        **pack_task_arrays("user_gram", {t: v.gram for t, v in stats.items()}),
        **pack_task_arrays("user_cross", {t: v.cross for t, v in stats.items()}),
    }


def unpack_cloning(arrays: dict[str, np.ndarray], features: str) -> dict[int, CloningStats]:
    grams, crosses = unpack_task_arrays("user_gram", arrays), unpack_task_arrays("user_cross", arrays)
    return {t: CloningStats(features, grams[t], crosses[t]) for t in grams}
