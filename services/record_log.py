"""An append-only file of records that survives a crash mid-write: the learner's journal and the agent's
outbox (docs/reliability.md, "Nothing lost").

Each record is framed as [length: 4 bytes][CRC-32 of the payload: 4 bytes][payload], little-endian, and
fsynced when appended (with `sync`), so once `append` returns the record is on disk. A process killed
in the middle of an append leaves a torn last record: opening the file keeps every whole record before
it and cuts the tail off, so the next append starts on a clean boundary.
"""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Iterable
from pathlib import Path

from services.atomic_files import atomic_write

_HEADER = struct.Struct("<II")
#: The largest record read back: a Trajectory's own wire limit (16 MiB) and room.
MAX_RECORD = 32 * 1024 * 1024


class RecordLog:
    """Records at `path` (created if missing). `records` holds what was on disk when opened; `torn` is
    the number of bytes cut off its end (0 for a clean file)."""

    def __init__(self, path: str | os.PathLike, sync: bool = True):
        self.path, self.sync = Path(path), sync
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.records, good = _read(self.path)
        self._file = open(self.path, "ab")  # noqa: SIM115 - held open for appends until close()
        self.torn = self._file.tell() - good
        if self.torn:
            self._file.truncate(good)
            self._flush(True)

    def append(self, payload: bytes, sync: bool | None = None) -> None:
        """Append one record; on disk when this returns if `sync` (default: the log's)."""
        if len(payload) > MAX_RECORD:
            raise ValueError(f"a record of {len(payload)} bytes, over the {MAX_RECORD} a log holds")
        self._file.write(_HEADER.pack(len(payload), zlib.crc32(payload)) + payload)
        self._flush(self.sync if sync is None else sync)

    def rewrite(self, payloads: Iterable[bytes]) -> None:
        """Replace the whole log with `payloads`, all at once (a crash leaves the old log or the new)."""
        self._file.close()
        atomic_write(self.path, b"".join(_HEADER.pack(len(p), zlib.crc32(p)) + p for p in payloads))
        self._file = open(self.path, "ab")  # noqa: SIM115

    def clear(self) -> None:
        self.rewrite(())

    def close(self) -> None:
        self._file.close()

    def _flush(self, sync: bool) -> None:
        self._file.flush()
        if sync:
            os.fsync(self._file.fileno())


def _read(path: Path) -> tuple[list[bytes], int]:
    """Every whole record of the file and the offset where they end (a torn or corrupt tail is left out)."""
    if not path.exists():
        return [], 0
    data = path.read_bytes()
    records, offset = [], 0
    while offset + _HEADER.size <= len(data):
        length, crc = _HEADER.unpack_from(data, offset)
        start, end = offset + _HEADER.size, offset + _HEADER.size + length
        if length > MAX_RECORD or end > len(data) or zlib.crc32(data[start:end]) != crc:
            break
        records.append(data[start:end])
        offset = end
    return records, offset
