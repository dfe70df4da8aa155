"""The suite keeps to itself: its peer-link sockets live in a run directory of this test session's own
(tests/conftest.py), never the machine-wide one a running sarl uses."""

from __future__ import annotations

import os
import stat
from pathlib import Path

from services.session import peer_socket


def test_this_session_has_a_private_run_directory_that_the_peer_links_use():
    run_dir = Path(os.environ["SARL_RUN_DIR"])
    assert run_dir != Path(f"/tmp/sarl-{os.getuid()}") and run_dir.name.startswith("sarl-test-")
    assert stat.S_IMODE(run_dir.stat().st_mode) == 0o700
    assert peer_socket("tb0", "tcp/127.0.0.1:7447").parent == run_dir
