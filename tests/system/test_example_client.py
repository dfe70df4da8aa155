"""The README's client for other languages, examples/drive.py, run as written against real services: it
imports nothing of sarl, switches the task, drives by Twist and reads the state back."""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

import pytest

from schemas import keys
from tests.helpers import endpoint, spawn, stop_all

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "drive.py"
pytestmark = pytest.mark.timeout(120)


def test_the_example_imports_only_zenoh_msgpack_and_the_standard_library():
    tree = ast.parse(EXAMPLE.read_text())
    names = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    names |= {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    assert names - set(sys.stdlib_module_names) == {"zenoh", "msgpack"}


def test_the_example_switches_the_task_drives_and_reads_the_state(services_net):
    port, _, tokens = services_net
    started = [spawn(["environment", "--robot", "tb5", "--mode", "realtime"], port), spawn(["world_control"], port)]
    try:
        assert tokens.wait(keys.alive("environment", "tb5")) and tokens.wait(keys.alive("world_control", "0"))
        out = subprocess.run(
            [sys.executable, str(EXAMPLE), endpoint(port), "tb5", "2"],
            capture_output=True,
            text=True,
            timeout=60,
            cwd="/",  # nothing of the repository on the path but what is installed
        )
    finally:
        stop_all(started)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "task 2 applied: paper-2" in out.stdout, out.stdout
    driven = float(re.search(r"driven ([0-9.]+) m, driven by teleop, task 2", out.stdout).group(1))
    assert driven > 0.2, out.stdout
