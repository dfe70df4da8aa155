"""The `sarl` command as a user runs it (a real subprocess)."""

from __future__ import annotations

import json
import subprocess
import sys

from schemas.messages import ALL_MESSAGES


def _sarl(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "sarl.cli", *args], capture_output=True, text=True, timeout=timeout)


def test_schema_prints_every_message_and_the_key_space():
    out = _sarl("schema")
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    assert set(doc["messages"]) == {m.__name__ for m in ALL_MESSAGES}
    assert any(k["key"] == "sarl/<robot>/env/cmd_vel" and k["request"] == "Twist" for k in doc["keys"])
    one = _sarl("schema", "Twist")
    assert json.loads(one.stdout)["title"] == "Twist"
    assert _sarl("schema", "Nope").returncode == 2


def test_scripted_demo_reports_each_paper_task():
    out = _sarl("demo", "--scripted")
    assert out.returncode == 0, out.stderr
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("│")]
    assert len(lines) == 5
    reached = [ln.split("│")[7].strip() for ln in lines]
    assert reached.count("yes") >= 3 and set(reached) <= {"yes", "no"}


def test_every_service_runs_as_a_module_and_as_a_sarl_command():

    for name in ("environment", "world_control", "agent", "learner", "teleop"):
        for argv in (
            [sys.executable, "-m", f"services.{name}", "--help"],
            [sys.executable, "-m", "sarl.cli", name, "--help"],
        ):
            out = subprocess.run(argv, capture_output=True, text=True, timeout=60)
            assert out.returncode == 0 and "usage:" in out.stdout, (argv, out.stderr)
    bad = subprocess.run(
        [sys.executable, "-m", "sarl.cli", "environment", "--mode", "turbo"], capture_output=True, text=True, timeout=60
    )
    assert bad.returncode == 2 and "--mode" in bad.stderr
