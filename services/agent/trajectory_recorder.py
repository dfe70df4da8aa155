"""The agent's episode recording (`sarl agent --record DIR`, on in `sarl demo`): every training trajectory
it sends, with what running it again needs, in `DIR/trajectories-<robot>.log` (a `services.record_log`
log, one msgpack map per record). `sarl replay` reads it (docs/experiments.md, "Replay").

A record: {"v": 1, "task": TaskSpec as a map, "start_seed": the seed the episode's start was drawn from,
"trajectory": the Trajectory's wire bytes}. Evaluation episodes are not sent, so not recorded.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import msgpack

from schemas.codec import CodecError, decode, encode
from schemas.messages import TaskSpec, Trajectory
from services.record_log import RecordLog

RECORD_VERSION = 1


def record_path(directory: str | os.PathLike, robot: str) -> Path:
    return Path(directory) / f"trajectories-{robot}.log"


class TrajectoryRecorder:
    """Appends records to `record_path(directory, robot)` (not fsynced per record: a recording, not a
    journal; a torn tail is cut off when it is read)."""

    def __init__(self, directory: str | os.PathLike, robot: str):
        Path(directory).mkdir(parents=True, exist_ok=True)
        self.log = RecordLog(record_path(directory, robot), sync=False)

    def add(self, trajectory: Trajectory, task: TaskSpec, start_seed: int) -> None:
        record = {
            "v": RECORD_VERSION,
            "task": task.model_dump(mode="json"),
            "start_seed": int(start_seed),
            "trajectory": encode(trajectory),
        }
        self.log.append(msgpack.packb(record, use_bin_type=True))

    def close(self) -> None:
        self.log.close()


def read_records(path: str | os.PathLike) -> Iterator[tuple[Trajectory, TaskSpec, int]]:
    """(trajectory, task, start seed) of every whole record; ValueError naming the file and record for one
    that does not decode."""
    log = RecordLog(path, sync=False)
    try:
        payloads = list(log.records)
    finally:
        log.close()
    for i, payload in enumerate(payloads):
        try:
            record = msgpack.unpackb(payload, raw=False)
            if not isinstance(record, dict) or record.get("v") != RECORD_VERSION:
                raise ValueError(f"not a version-{RECORD_VERSION} episode record")
            yield (
                decode(Trajectory, record["trajectory"]),
                TaskSpec.model_validate(record["task"]),
                record["start_seed"],
            )
        except (CodecError, ValueError, KeyError, TypeError, msgpack.UnpackException) as exc:
            raise ValueError(f"{path}: record {i} does not decode: {exc}") from exc
