"""`sarl record` on a live system (services/recording/): every episode the agent reports is in the MCAP, step for
step, with the task's patches drawn from world_control's description; `sarl record` killed with SIGKILL
mid-episode leaves a file that reads to its last finished episode; a malformed StepResult is counted and
dropped; a bad request is one line."""

from __future__ import annotations

import io
import json
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from deploy.supervisor import Supervisor
from schemas import keys
from schemas.messages import EpisodeMetrics, StepResult
from services.recording.mcap_file import read_messages
from services.recording.recorder import Recorder
from tests.helpers import Collector, Lines, endpoint, free_port, service_env, stop

ROOT = Path(__file__).resolve().parents[2]


def _ends(path: Path) -> list[dict]:
    return [json.loads(m.data) for topic, _, m, _ in read_messages(path)
            if topic == "/tb0/events" and json.loads(m.data)["event"] == "episode_end"]  # fmt: skip


def test_a_recording_of_a_run_holds_every_episode_the_agent_reported_step_for_step(tmp_path):
    port, path, seen = free_port(), tmp_path / "run.mcap", {}
    sup = Supervisor(listen=(endpoint(port),), out=io.StringIO(), extra_args={"agent": ["--episodes", "1"]})

    def on_router(router) -> None:  # subscribed before any agent starts: it misses nothing
        seen["metrics"] = Collector(router, keys.AGENT_METRICS_ALL, EpisodeMetrics)
        seen["recorder"] = Recorder(router, path)
        seen["thread"] = threading.Thread(target=seen["recorder"].run, daemon=True)
        seen["thread"].start()
        router.put(keys.env_state("tb9"), b"\xc1 not msgpack")  # logged, counted, dropped; recording goes on
        router.put(keys.env_state("tb9"), bytes(StepResult.max_bytes + 1))  # counted before it is even copied

    try:
        sup.start(on_router=on_router)
        sup.run(until=lambda: sup.finished("agent"))
        assert sup.finished("agent")
        metrics = seen["metrics"]
        assert metrics.wait(5, timeout=30)
    finally:
        if "recorder" in seen:
            seen["recorder"].stop.set()
            seen["thread"].join(timeout=30)
        sup.stop()
    reported = sorted((m.episode, m.steps, m.success) for m in metrics.items)
    recorded = sorted((e["episode"], e["steps"], e["success"]) for e in _ends(path))
    assert recorded == reported and len(reported) >= 5
    messages = list(read_messages(path))
    odom = [m for topic, _, m, _ in messages if topic == "/tb0/odom"]
    assert len(odom) == sum(steps + 1 for _, steps, _ in reported)  # a pose after each reset and each step
    assert seen["recorder"].summary.dropped == {"bad StepResult": 1, "oversized": 1}
    # the paper's tasks have no patches; each task's TaskSpec came from env/world, or else from world_control
    recorder = seen["recorder"]
    assert {i for _, i in recorder.heard_tasks} | set(recorder.tasks) == {1, 2, 3, 4, 5}
    assert all(recorder.tasks.values()) and {r for r, _ in recorder.heard_tasks} == {"tb0"}
    assert {m.markers[0].ns for topic, _, m, _ in messages if topic == "/tb0/markers"} == {"arena"}


def test_sarl_record_killed_mid_episode_leaves_every_finished_episode_readable(tmp_path):
    port, path = free_port(), tmp_path / "live.mcap"
    sup = Supervisor(listen=(endpoint(port),), out=io.StringIO(), extra_args={"agent": ["--episodes", "3"]})
    seen = {}

    def on_router(router) -> None:
        seen["metrics"] = Collector(router, keys.AGENT_METRICS_ALL, EpisodeMetrics)
        proc = subprocess.Popen([sys.executable, "-m", "sarl.cli", "record", str(path), "--connect", endpoint(port)],
                                env=service_env(port), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                start_new_session=True, cwd=ROOT)  # fmt: skip
        seen["proc"], seen["lines"] = proc, Lines(proc)
        assert seen["lines"].wait("recording to", timeout=60), seen["lines"].text

    runner = None
    try:
        sup.start(on_router=on_router)
        runner = threading.Thread(target=sup.run, kwargs={"until": lambda: sup.finished("agent")}, daemon=True)
        runner.start()
        deadline = time.monotonic() + 120
        while len(_ends(path)) < 3:  # the file reads while it is written: each commit is whole
            assert time.monotonic() < deadline and seen["proc"].poll() is None, seen["lines"].text
            time.sleep(0.05)  # a file growing has no event to wait on
        seen["proc"].send_signal(signal.SIGKILL)
        seen["proc"].wait(timeout=10)
        with seen["metrics"].cond:
            reported = {m.episode: (m.steps, m.success) for m in seen["metrics"].items}
    finally:
        if "proc" in seen and seen["proc"].poll() is None:
            stop(seen["proc"], signal.SIGKILL)
        sup.stop()
        if runner is not None:
            runner.join(timeout=30)
    ends = _ends(path)
    assert len(ends) >= 3
    assert all(reported[e["episode"]] == (e["steps"], e["success"]) for e in ends)  # each whole, as reported
    assert [e["episode"] for e in ends] == sorted(e["episode"] for e in ends)


def test_bad_requests_to_sarl_record_and_sarl_bag_are_one_line(tmp_path):
    def sarl(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "sarl.cli", *args], capture_output=True, text=True,
                              timeout=60, cwd=ROOT)  # fmt: skip

    done = sarl("record", str(tmp_path / "x.mcap"), "--episodes", "0")
    assert done.returncode == 2
    assert done.stderr.strip().splitlines()[-1] == "sarl: --episodes and --seconds must be positive"
    port = free_port()  # nobody listens there
    done = sarl("record", str(tmp_path / "y.mcap"), "--connect", endpoint(port), "--seconds", "1")
    assert done.returncode == 2 and endpoint(port) in done.stderr and "Traceback" not in done.stderr
    (tmp_path / "notes.mcap").write_text("no")
    done = sarl("bag", str(tmp_path / "notes.mcap"), str(tmp_path / "bag"))
    assert done.returncode == 2 and "not an MCAP file" in done.stderr and not (tmp_path / "bag").exists()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["sigterm", "sigkill"])
def test_sarl_up_record_writes_the_run_finished_on_sigterm_and_readable_after_sigkill(tmp_path, sig):
    """SIGTERM: the supervisor stops and closes the file with its summary. SIGKILL of the whole group:
    no summary, but every episode finished before the kill reads back whole."""
    from services.recording.mcap_file import ends_whole
    from tests.helpers import spawn

    port, path = free_port(), tmp_path / "up.mcap"
    if sig == signal.SIGTERM:
        bad = subprocess.run([sys.executable, "-m", "sarl.cli", "up", "--record", str(tmp_path / "no" / "x.mcap")],
                             capture_output=True, text=True, timeout=60, cwd=ROOT)  # fmt: skip
        assert bad.returncode == 2 and "cannot write the recording" in bad.stderr and "Traceback" not in bad.stderr
    up = spawn(["up", "--record", str(path), "--episodes", "1", "--listen", endpoint(port)], port)
    lines = Lines(up)
    try:
        deadline = time.monotonic() + 120
        while not path.exists() or len(_ends(path)) < 2:
            assert time.monotonic() < deadline and up.poll() is None, lines.text
            time.sleep(0.05)  # a file growing has no event to wait on
        rc, rest = stop(up, sig, timeout=30)
    finally:
        if up.poll() is None:
            stop(up, signal.SIGKILL)
    text = lines.text + rest  # the reader thread and stop() share the pipe
    if sig == signal.SIGTERM:
        assert rc == 0, text
        assert ends_whole(path)  # closed with its summary: the finished form
        assert "recorded " in text and f"to {path} (tb0: " in text and "dropped: none" in text
    else:
        assert not ends_whole(path)  # no summary: killed
        assert len(_ends(path)) >= 2  # and yet every finished episode reads


def test_sarl_up_trains_from_a_ros_2_bag_of_teleop_with_the_target_given(tmp_path):
    """A bag as a ROS 2 TurtleBot 2 records it (`/cmd_vel`, `/odom`, no target in it): `sarl up --demos
    BAG.mcap --demos-target X,Y` turns it into demonstrations once, and Q-learning's user policy, which
    cannot run without demonstrations, drives every episode of a `user` stage from them."""
    import json as json_

    from deploy.up import UpOptions, supervisor
    from tests.helpers import ros_bag

    poses = [(-2.0 + 0.15 * i, -1.0 + 0.05 * i, 0.3) for i in range(30)]
    bag = ros_bag(tmp_path / "tb2-teleop", poses, [(0.3, 0.0 if i % 4 else 0.4) for i in range(30)])
    curriculum = tmp_path / "user.json"
    curriculum.write_text(json_.dumps({"stages": [{"tasks": [1], "episodes_per_task": 2, "policy": "user"}],
                                       "default_algorithm": "q-learning", "max_steps": 30}))  # fmt: skip
    port, seen = free_port(), {}
    opts = UpOptions(demos=bag, demos_target="2.5,0.5", curriculum=curriculum, algorithm="q-learning",
                     listen=endpoint(port), state_dir=tmp_path / "state")  # fmt: skip
    sup, runner = supervisor(opts), None
    sup.out = io.StringIO()
    try:
        sup.start(on_router=lambda router: seen.setdefault("m", Collector(router, keys.AGENT_METRICS_ALL,
                                                                              EpisodeMetrics)))  # fmt: skip
        # under sarl up an agent stays alive after its curriculum: the two episodes' metrics end the run
        runner = threading.Thread(target=sup.run, kwargs={"until": lambda: len(seen["m"].items) >= 2}, daemon=True)
        runner.start()
        assert seen["m"].wait(2, timeout=60), sup.out.getvalue()[-3000:]
        assert sup.failure is None, sup.failure
    finally:
        sup.stop()
        if runner is not None:
            runner.join(timeout=30)
    assert [m.policy_source for m in seen["m"].items] == ["user", "user"]
    assert (tmp_path / "state" / "demonstrations.msgpack").exists()  # converted once, in the state directory

    def up(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "sarl.cli", "up", *args], capture_output=True, text=True,
                              timeout=60, cwd=ROOT)  # fmt: skip

    done = up("--demos", str(tmp_path / "user.json"), "--demos-target", "1,1")
    assert done.returncode == 2 and "--demos-target needs --demos FILE.mcap" in done.stderr
    done = up("--demos", str(bag), "--demos-target", "1,east")
    assert done.returncode == 2 and "--demos-target: expected X,Y in m, got '1,east'" in done.stderr
    done = up("--demos", str(bag))
    assert done.returncode == 1 and "bad demonstrations" in done.stderr and "no target known" in done.stderr


def test_a_flood_the_recorder_cannot_keep_up_with_is_counted_not_queued_without_bound(tmp_path):
    """The queue between zenoh's thread and the recorder is bounded: past it, a StepResult is counted as
    `recorder behind` and dropped (here the recorder is not taking any, and the bound is 3)."""
    from tests.helpers import router

    port = free_port()
    with router(port) as session:
        recorder = Recorder(session, tmp_path / "flood.mcap")
        recorder.samples = queue.Queue(maxsize=3)
        for _ in range(10):
            session.put(keys.env_state("tb0"), b"state")
        deadline = time.monotonic() + 10
        while recorder.samples.qsize() + recorder.summary.dropped["recorder behind"] < 10:
            assert time.monotonic() < deadline, recorder.summary.dropped
            time.sleep(0.01)  # deliveries on zenoh's thread have no event to wait on
        assert recorder.samples.qsize() == 3 and recorder.summary.dropped["recorder behind"] == 7
        recorder.stop.set()
        recorder.run()  # stops at once, closes the file
