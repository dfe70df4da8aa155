"""The command line when things go wrong, each case a real process: an expected failure is one clear line
and a non-zero exit, Ctrl-C stops cleanly (and `sarl demo` keeps what it did), and the learner's control
commands have one spelling."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from schemas import keys
from schemas.messages import EpisodeMetrics
from tests.helpers import Collector, Lines, client, endpoint, free_port, service_env, spawn, stop

pytestmark = pytest.mark.timeout(180)


def _sarl(*args: str, timeout: float = 60) -> tuple[subprocess.CompletedProcess, float]:
    t0 = time.monotonic()
    out = subprocess.run(
        [sys.executable, "-m", "sarl.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        stdin=subprocess.DEVNULL,
        env={**service_env(free_port()), "SARL_ZENOH_CONNECT": ""},
    )
    return out, time.monotonic() - t0


@pytest.mark.parametrize(
    "command", [["learner", "status"], ["environment"], ["learner", "--algorithm", "reinforce"], ["status"]]
)
def test_no_router_is_one_line_naming_the_endpoint_and_what_to_do(command):
    port = free_port()
    out, seconds = _sarl(*command, "--connect", endpoint(port))
    assert out.returncode == 1, out
    assert "Traceback" not in out.stderr + out.stdout, out.stderr
    lines = [ln for ln in out.stderr.splitlines() if ln.strip() and "pybullet build time" not in ln]
    assert len(lines) == 1 and endpoint(port) in lines[0], out.stderr
    assert command == ["status"] or "sarl router" in lines[0], out.stderr  # `sarl status` has its own line
    assert seconds < 10, f"{seconds:.1f} s to fail"  # it waited 10.5 s and then raised, before


def test_a_taken_port_names_itself_and_listen_and_sarl_router_stops_on_ctrl_c():
    port = free_port()
    router = spawn(["router", "--listen", endpoint(port)], port)
    try:
        assert Lines(router).wait("listening on", timeout=30)
        out, _ = _sarl("up", "--listen", endpoint(port))
        assert out.returncode == 1 and "Traceback" not in out.stderr, out.stderr
        assert f"cannot listen on {endpoint(port)}" in out.stderr and "--listen" in out.stderr, out.stderr
        with client(port) as session:  # the bare router routes
            assert session.info.routers_zid()
    finally:
        rc, text = stop(router, signal.SIGINT)
    assert rc == 0 and "Traceback" not in text, text


def test_ctrl_c_while_sarl_up_waits_for_a_remote_learner_says_so():
    port = free_port()
    up = spawn(["up", "--no-learner", "--listen", endpoint(port)], port)
    try:
        lines = Lines(up)
        assert lines.wait("waiting for remote learner", timeout=60), lines.text
    finally:
        rc, rest = stop(up, signal.SIGINT, timeout=30)
    text = lines.text + rest  # what the reader thread had not taken yet when the process ended
    assert rc == 130, text
    assert "stopped while waiting for remote learner" in text and "not seen within" not in text, text
    assert "Traceback" not in text, text


def test_the_learner_control_commands_have_one_spelling():
    top, _ = _sarl("--help")
    words = " ".join(top.stdout.split())  # argparse wraps its lines
    assert "learner-control" not in words and "sarl learner status|checkpoint|swap" in words, top.stdout
    status, _ = _sarl("learner", "status", "--help")
    assert status.stdout.startswith("usage: sarl learner status"), status.stdout
    learner, _ = _sarl("learner", "--help")
    assert "sarl learner swap ALGORITHM" in learner.stdout, learner.stdout


def test_ctrl_c_in_sarl_demo_exits_130_and_writes_what_was_done(tmp_path):
    port = free_port()
    demo = spawn(["demo", "--runs", str(tmp_path), "--listen", endpoint(port)], port)
    lines = Lines(demo)
    try:
        assert lines.wait("services up", timeout=90), lines.text
        with client(port) as session:
            metrics = Collector(session, keys.AGENT_METRICS_ALL, EpisodeMetrics)
            assert metrics.wait(20, timeout=90), lines.text
    finally:
        rc, rest = stop(demo, signal.SIGINT, timeout=60)
    text = lines.text + rest  # what the reader thread had not taken yet when the process ended
    assert rc == 130, text
    assert "Traceback" not in text and "interrupted after" in text, text
    (run,) = list(Path(tmp_path).iterdir())
    summary = json.loads((run / "summary.json").read_text())
    assert summary["interrupted"] and not summary["every_task_ends_at_90"] and summary["episodes"] >= 20
    assert len((run / "metrics.csv").read_text().splitlines()) == summary["episodes"] + 1  # header + one per episode


def test_a_bad_file_or_an_unknown_algorithm_is_one_line_naming_it(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"stages": 3}')
    cases = [
        (["agent", "--curriculum", str(bad)], 1, "bad curriculum", "stages"),
        (["up", "--curriculum", str(tmp_path / "missing.json")], 1, "bad curriculum", "missing.json"),
        (["up", "--demos", str(bad)], 1, "bad demonstrations", "bad.json"),
        (["learner", "--config", str(bad)], 2, "cannot read the learner config", "bad.json"),
        (["learner", "--algorithm", "nope"], 2, "invalid choice: 'nope'", "reinforce"),
    ]
    for argv, rc, what, named in cases:
        out, seconds = _sarl(*argv)
        lines = [ln for ln in out.stderr.splitlines() if ln.strip() and "pybullet build time" not in ln]
        assert out.returncode == rc and what in lines[-1] and named in lines[-1], (argv, out.stderr)
        assert "Traceback" not in out.stderr and seconds < 10, (argv, out.stderr)


def test_sarl_up_stops_at_once_on_a_corrupt_checkpoint_with_the_learners_own_line(tmp_path):
    """A malformed hub.json: the learner exits with EXIT_UNMENDABLE and the supervisor stops on that exit
    with its line, instead of waiting out the ready timeout (30 s) for a learner that no restart mends."""
    checkpoint = tmp_path / "learner"
    checkpoint.mkdir()
    (checkpoint / "hub.json").write_text('{"active": "reinforce", "version": ')
    args = ["up", "--listen", endpoint(free_port()), "--checkpoint-dir", str(checkpoint)]
    out = subprocess.run([sys.executable, "-m", "sarl.cli", *args], capture_output=True, text=True, timeout=120,
                         stdin=subprocess.DEVNULL)  # fmt: skip
    text = out.stdout + out.stderr
    assert out.returncode == 1 and "Traceback" not in text, text
    line = text.split("learner cannot run: ")[1].splitlines()[0]  # (before: "not ready within 30 s")
    assert line.startswith("sarl learner: cannot resume from ") and "hub.json" in line, text
    assert "restarting" not in text and "not ready within" not in text, text
