"""Crash-safe writes (services/atomic_files.py): a whole file or none, never through a planted link."""

from __future__ import annotations

import pytest

from services.atomic_files import atomic_write

pytestmark = pytest.mark.timeout(120)


def test_atomic_write_replaces_whole_files_and_never_writes_through_a_planted_link(tmp_path):
    target, victim = tmp_path / "hub.json", tmp_path / "victim"
    victim.write_text("precious")
    atomic_write(target, b"one")
    (tmp_path / ".hub.json.tmp").symlink_to(victim)  # where a naive writer would put its temporary file
    atomic_write(target, lambda f: f.write(b"two"))
    assert target.read_bytes() == b"two" and victim.read_text() == "precious"

    def fail(f):
        f.write(b"half")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        atomic_write(target, fail)
    assert target.read_bytes() == b"two"  # the old content survives a failed write
    assert sorted(p.name for p in tmp_path.iterdir()) == [".hub.json.tmp", "hub.json", "victim"]
