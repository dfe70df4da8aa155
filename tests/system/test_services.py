"""Each service as a real process on a real zenoh router (127.0.0.1, free port, multicast off)."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest
import zenoh

from schemas import keys
from schemas.codec import encode
from schemas.messages import Action, ResetRequest, StepResult, TaskRequest, TaskSpec, Twist, Vector3
from services.demonstrations import load_demonstrations
from services.queries import QueryError, query
from tests.helpers import Collector, error_text, free_port, service_drops, service_env, spawn, stop, stop_all

pytestmark = pytest.mark.timeout(120)


def test_environment_lockstep_serves_and_survives_bad_input(services_net):
    port, session, tokens = services_net
    env = spawn(["environment", "--robot", "tb3"], port)
    try:
        assert tokens.wait(keys.alive("environment", "tb3")), "environment never became ready"
        states = Collector(session, keys.env_state("tb3"), StepResult)
        first = query(session, keys.env_reset("tb3"), ResetRequest(robot="tb3", episode=4, seed=1), StepResult)
        assert first.episode == 4 and first.step == 0 and 1.4 < first.observation.d < 3.1

        # garbage everywhere: dropped and counted, errors returned for queries, the service keeps serving
        session.put(keys.env_action("tb3"), b"\x93\xff garbage")
        session.put(keys.env_action("tb3"), encode(Action(robot="tb3", episode=99, step=0, linear=1.0)))  # stale
        replies = list(session.get(keys.env_reset("tb3"), payload=b"not msgpack", timeout=5))
        assert len(replies) == 1 and replies[0].err is not None
        assert error_text(replies[0]).startswith("invalid: malformed ResetRequest"), error_text(replies[0])
        session.put(keys.env_action("tb3"), encode(Action(robot="tb3", episode=4, step=0, linear=0.5, angular=0.2)))
        assert states.wait(2)  # the reset's and the real step's
        step = states.items[-1]
        assert step.step == 1 and step.applied_linear == 0.5 and step.episode == 4
        again = query(session, keys.env_reset("tb3"), ResetRequest(robot="tb3", episode=5, seed=1), StepResult)
        assert again.observation == first.observation  # same seed, same start: deterministic over the wire
        rc, out = stop(env, signal.SIGTERM)
        assert rc == 0, out
        assert "dropped messages" in out and "env/action" in out and "stale action" in out
    finally:
        if env.poll() is None:
            stop(env, signal.SIGKILL)


def test_sigint_exits_cleanly(services_net):
    port, _session, tokens = services_net
    learner = spawn(["learner"], port)
    try:
        assert tokens.wait(keys.alive("learner", "0"))
    finally:
        rc, out = stop(learner, signal.SIGINT)
    assert rc == 0, out
    assert tokens.wait(keys.alive("learner", "0"), present=False, timeout=5)


def test_realtime_mode_latest_command_wins_and_stops_when_stale(services_net):
    port, session, tokens = services_net
    env = spawn(["environment", "--robot", "tb4", "--mode", "realtime"], port)
    try:
        assert tokens.wait(keys.alive("environment", "tb4"))
        states = Collector(session, keys.env_state("tb4"), StepResult)
        pub = session.declare_publisher(keys.env_cmd_vel("tb4"), express=True)
        assert states.wait(3)
        t_end = time.monotonic() + 1.0
        while time.monotonic() < t_end:  # 10 Hz commands for 1 s: forward at 0.5 m/s
            pub.put(encode(Twist(linear=Vector3(x=0.5))))
            time.sleep(0.1)
        moving = states.items[-1]
        assert moving.applied_linear == pytest.approx(0.5)
        n = len(states.items)
        assert states.wait(n + 12, timeout=5)  # 12 states later (1.2 s on a 10 Hz clock), no command since
        late = states.items[-1]
        assert late.applied_linear == 0.0 and late.applied_angular == 0.0  # stale: zero velocity
        assert late.distance_driven > 0.3  # it did drive
        # the clock, from the states' own arrival times: 12 intervals over the time they took
        rate = 12 / (states.times[n + 11] - states.times[n - 1])
        assert 8 < rate < 12.5, rate  # a 10 Hz clock
        pub.undeclare()
    finally:
        rc, out = stop(env)
        assert rc == 0, out


def test_world_control_applies_the_task_to_the_environment(services_net):
    port, session, tokens = services_net
    env = spawn(["environment", "--robot", "tb5"], port)
    world = spawn(["world_control"], port)
    try:
        assert tokens.wait(keys.alive("environment", "tb5")) and tokens.wait(keys.alive("world_control", "0"))
        spec = query(session, keys.world_task("tb5"), TaskRequest(index=3, robot="tb5"), TaskSpec, timeout=10)
        assert (spec.index, spec.mu1, spec.mu2) == (3, 10.0, 0.1)
        first = query(session, keys.env_reset("tb5"), ResetRequest(robot="tb5", episode=0, seed=0), StepResult)
        assert first.task_index == 3  # the environment now runs task 3
        with pytest.raises(QueryError, match="task index must be in"):
            query(session, keys.world_task("tb5"), TaskRequest(index=5000, robot="tb5"), TaskSpec, timeout=10)
        with pytest.raises(QueryError, match="no service answered"):
            query(session, keys.world_task("nobody"), TaskRequest(index=2, robot="nobody"), TaskSpec, timeout=10)
        # the key names the robot (the secure profile grants a robot its own key): another robot's request
        # on it is refused, and that robot's task is not changed
        with pytest.raises(QueryError, match="for robot 'tb6' on sarl/tb5/world/task"):
            query(session, keys.world_task("tb5"), TaskRequest(index=1, robot="tb6"), TaskSpec, timeout=10)
        again = query(session, keys.env_reset("tb5"), ResetRequest(robot="tb5", episode=1, seed=0), StepResult)
        assert again.task_index == 3
    finally:
        outputs = stop_all((world, env))
    assert all(rc == 0 for rc, _ in outputs), outputs


def test_teleop_refuses_a_non_terminal_without_a_script():
    out = subprocess.run(
        [sys.executable, "-m", "sarl.cli", "teleop"],
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2 and "not a terminal" in out.stderr


def test_scripted_teleop_drives_the_robot_and_records_demonstrations(services_net, tmp_path):
    port, session, tokens = services_net
    env = spawn(["environment", "--robot", "tb6", "--mode", "realtime"], port)
    try:
        assert tokens.wait(keys.alive("environment", "tb6"))
        states = Collector(session, keys.env_state("tb6"), StepResult)
        twists = Collector(session, keys.env_cmd_vel("tb6"), Twist)
        assert states.wait(2)
        record = tmp_path / "demos.msgpack"
        out = subprocess.run(
            [
                sys.executable,
                "-m",
                "sarl.cli",
                "teleop",
                "--robot",
                "tb6",
                "--keys",
                "iiiiijjjiiik",
                "--record",
                str(record),
            ],
            env=service_env(port),
            capture_output=True,
            text=True,
            timeout=60,
            stdin=subprocess.DEVNULL,
        )
        assert out.returncode == 0, out.stderr
        assert twists.wait(13)
        sent = twists.items
        assert sent[0].linear.x == 0.5 and sent[5].angular.z == 1.0 and sent[-1] == Twist()  # zero at the end
        for s in sent:
            assert s.linear.y == s.linear.z == s.angular.x == s.angular.y == 0.0
        assert any(r.applied_linear == 0.5 for r in states.items)  # the robot followed the keys
        demos = load_demonstrations(record)
        assert len(demos) == 1 and set(demos[0].action_indices.tolist()) <= {0, 1}
        assert 0 in demos[0].action_indices and 1 in demos[0].action_indices
    finally:
        rc, out = stop(env)
        assert rc == 0, out


def test_teleop_gives_up_cleanly_without_a_router():
    port = free_port()
    out = subprocess.run(
        [sys.executable, "-m", "sarl.cli", "teleop", "--keys", "i", "--connect", f"tcp/127.0.0.1:{port}"],
        capture_output=True,
        text=True,
        timeout=60,
        stdin=subprocess.DEVNULL,
        env={**service_env(port), "SARL_ZENOH_CONNECT": ""},
    )
    assert out.returncode == 1 and "no zenoh router answers" in out.stderr and "Traceback" not in out.stderr


def test_reply_key_selector_for_unknown_policy_task(services_net):
    port, session, tokens = services_net
    learner = spawn(["learner", "--algorithm", "reinforce"], port)
    try:
        assert tokens.wait(keys.alive("learner", "0"))
        replies = list(session.get("sarl/learner/policy/*/2", timeout=5))
        assert len(replies) == 1 and replies[0].ok is not None
        assert "reinforce" in str(replies[0].ok.key_expr)
        bad = list(session.get("sarl/learner/policy/x/notanumber", timeout=5))
        assert bad and bad[0].err is not None
    finally:
        rc, out = stop(learner)
        assert rc == 0, out


def test_learner_drops_malformed_input_and_keeps_serving(services_net):
    from schemas.messages import LearnerCommand, LearnerStatus

    port, session, tokens = services_net
    learner = spawn(["learner", "--algorithm", "q-learning"], port)
    try:
        assert tokens.wait(keys.alive("learner", "0"))
        session.put(keys.agent_trajectory("tb0"), b"\x00\x01garbage")
        session.put(keys.agent_trajectory("tb0"), encode(TaskRequest(index=1)))  # valid msgpack, wrong message
        # counted before the stop (queries go first, so on a busy host the two may still wait when it comes)
        status = service_drops(session, "learner", "0", "agent/trajectory", 2)
        assert status.dropped.get("agent/trajectory", 0) == 2, status
        with pytest.raises(QueryError, match="malformed LearnerCommand"):
            query(session, keys.LEARNER_CONTROL, TaskRequest(index=1), LearnerStatus)
        replies = list(session.get(keys.LEARNER_CONTROL, payload=b"\x81\xa7command\xa4swap", timeout=5))
        assert len(replies) == 1 and replies[0].err is not None
        assert error_text(replies[0]).startswith("invalid: malformed LearnerCommand: "), error_text(replies[0])
        assert "swap needs 'algorithm'" in error_text(replies[0])
        status = query(session, keys.LEARNER_CONTROL, LearnerCommand(command="status"), LearnerStatus)
        assert status.active == "q-learning" and status.trajectories_consumed == 0
    finally:
        rc, out = stop(learner)
    assert rc == 0, out
    assert "agent/trajectory" in out and "dropped messages" in out


def test_interactive_teleop_in_a_terminal_keys_deadman_and_quit(services_net):
    """The terminal path in a real pty: it waits for the environment before it says it is ready, then the
    banner with the robot id, a status line that follows the keys and the robot, the 0.5 s dead-man, a
    line when the environment goes and comes back, Ctrl-C to quit, zero on the way out."""
    import fcntl
    import os
    import pty
    import select
    import struct
    import termios

    port, session, tokens = services_net
    twists = Collector(session, keys.env_cmd_vel("tb8"), Twist)
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))  # tmux's default width
    screen = [b""]

    def redraws(since: int) -> list[str]:
        """The status lines drawn since byte `since`, as the terminal would show each."""
        return [part.split("\r")[0] for part in screen[0][since:].decode(errors="replace").split("\r\x1b[K")[1:]]

    def read_until(text: bytes, timeout: float = 20.0) -> bool:
        deadline = time.monotonic() + timeout
        while text not in screen[0] and time.monotonic() < deadline:
            ready, _, _ = select.select([master], [], [], 0.2)
            if ready:
                screen[0] += os.read(master, 65536)
        return text in screen[0]

    def controlling_terminal():  # in the child, before exec: its own session, the pty as its terminal
        os.setsid()
        fcntl.ioctl(0, termios.TIOCSCTTY, 0)

    proc = subprocess.Popen(
        [sys.executable, "-m", "sarl.cli", "teleop", "--robot", "tb8"],
        stdin=slave,
        stdout=slave,
        stderr=subprocess.PIPE,
        env=service_env(port),
        text=True,
        preexec_fn=controlling_terminal,
    )
    os.close(slave)
    env = None
    try:
        assert tokens.wait(keys.alive("teleop", "tb8"))
        assert read_until(b"waiting for the environment of tb8"), screen[0]
        assert b"ready" not in screen[0]  # no environment, so not ready
        env = spawn(["environment", "--robot", "tb8", "--mode", "realtime"], port)
        assert read_until(b"ready: Twists go to sarl/tb8/env/cmd_vel"), screen[0]
        assert b"sarl teleop: driving tb8" in screen[0] and b"Ctrl-C: quit" in screen[0]
        os.write(master, b"q")
        os.write(master, b"i")
        assert read_until(b"sending +0.55 m/s"), screen[0][-2000:]  # q scaled 0.5 by 1.1, i drives forward
        assert read_until(b"teleop drives | d "), screen[0][-2000:]
        lines = [line for line in redraws(0) if line.startswith(("sending", "scale"))]
        assert len(lines) >= 2 and max(len(line) for line in lines) < 80, max(lines, key=len)  # never wraps
        fcntl.ioctl(master, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 160, 0, 0))  # the terminal widens
        wide = len(screen[0])
        assert read_until(b"teleop drives | task 1 ep"), screen[0][-2000:]
        assert any(line.startswith("scale 0.55 m/s 1.10 rad/s") for line in redraws(wide)), redraws(wide)[-3:]
        assert any(t.linear.x == pytest.approx(0.55) for t in twists.items), "the key did not drive"
        n = len(twists.items)
        assert twists.wait(n + 10, timeout=5)  # 1 s later, with no key pressed since
        assert twists.items[-1] == Twist()  # the dead-man stopped the robot
        stop(env)
        assert read_until(b"environment of tb8 gone"), screen[0][-2000:]
        env = spawn(["environment", "--robot", "tb8", "--mode", "realtime"], port)
        assert read_until(b"environment of tb8 back"), screen[0][-2000:]
        os.write(master, b"\x03")  # Ctrl-C: SIGINT from the terminal, as for a person at the keyboard
        assert proc.wait(timeout=15) == 0
        assert twists.items[-1] == Twist()
    finally:
        if proc.poll() is None:
            stop(proc, signal.SIGKILL)
        if env is not None and env.poll() is None:
            stop(env)
        os.close(master)


def test_learner_resumes_from_its_checkpoint_dir_and_stays_exactly_once(services_net, tmp_path):
    import numpy as np

    from schemas.messages import LearnerCommand, LearnerStatus, Trajectory

    port, session, tokens = services_net

    def traj(seq):
        rng = np.random.default_rng(seq)
        return Trajectory(
            robot="tb9",
            episode=seq,
            seq=seq,
            run="r1",
            task_index=2,
            policy_source="user",
            states=rng.uniform(0.5, 2, (6, 2)),
            discrete_states=np.zeros((6, 4), dtype=np.int64),
            actions=rng.normal(size=(5, 2)),
            action_indices=np.full(5, -1),
            rewards=np.zeros(5),
            terminated=False,
            truncated=True,
            success=False,
        )

    def status():
        return query(session, keys.LEARNER_CONTROL, LearnerCommand(command="status"), LearnerStatus)

    def consumed_reaches(n):
        deadline = time.monotonic() + 20
        while status().trajectories_consumed < n and time.monotonic() < deadline:
            time.sleep(0.05)  # polling the learner's own count, with a deadline
        return status().trajectories_consumed

    args = ["learner", "--algorithm", "reinforce", "--checkpoint-dir", str(tmp_path / "ck")]
    first = spawn(args, port)
    try:
        assert tokens.wait(keys.alive("learner", "0"))
        for seq in range(3):
            session.put(keys.agent_trajectory("tb9"), encode(traj(seq)))
        assert consumed_reaches(3) == 3
    finally:
        rc, out = stop(first)
    assert rc == 0, out
    assert tokens.wait(keys.alive("learner", "0"), present=False, timeout=10)
    second = spawn(args, port)
    try:
        assert tokens.wait(keys.alive("learner", "0"))
        assert status().trajectories_consumed == 3  # resumed, not started over
        session.put(keys.agent_trajectory("tb9"), encode(traj(2)))  # a replay across the restart
        session.put(keys.agent_trajectory("tb9"), encode(traj(3)))
        assert consumed_reaches(4) == 4
        assert "duplicates dropped 1, lost 0" in status().message
    finally:
        rc, out = stop(second)
    assert rc == 0 and "resumed from" in out, out


def test_a_twin_refuses_to_start_beside_a_live_service(services_net):
    port, session, tokens = services_net
    env = spawn(["environment", "--robot", "tb8"], port)
    try:
        assert tokens.wait(keys.alive("environment", "tb8"))
        twin = spawn(["environment", "--robot", "tb8"], port)
        try:
            twin_out, _ = twin.communicate(timeout=60)
        finally:
            stop_all([twin])  # a twin that did not refuse is stopped with the test
        assert twin.returncode == 1 and "already alive" in twin_out, twin_out
        first = query(session, keys.env_reset("tb8"), ResetRequest(robot="tb8", episode=1, seed=1), StepResult)
        assert first.step == 0 and env.poll() is None  # the original still serves
    finally:
        rc, out = stop(env)
    assert rc == 0, out


def test_the_learner_answers_its_operator_between_two_trajectories_of_a_backlog(services_net):
    """2,000 trajectories queued at a PG-ELLA learner (its slowest consumer): a status query is answered
    while the backlog is still being worked off (issue 25, item 5: it used to wait behind all of it)."""
    from schemas.messages import LearnerCommand, LearnerStatus
    from tests.helpers import learner_status, trajectory

    port, session, tokens = services_net
    learner = spawn(["learner", "--algorithm", "pg-ella"], port)
    try:
        assert tokens.wait(keys.alive("learner", "0"))
        backlog = [trajectory("tb8", seq, task=1 + seq % 5, h=100, source="user") for seq in range(2000)]
        backlog = [encode(t.model_copy(update={"run": "r"})) for t in backlog]
        for payload in backlog:  # blocking, as the agent's publisher is: none dropped on the way out
            session.put(keys.agent_trajectory("tb8"), payload, congestion_control=zenoh.CongestionControl.BLOCK)
        asked = query(session, keys.LEARNER_CONTROL, LearnerCommand(command="status"), LearnerStatus, 60.0)
        later = query(session, keys.LEARNER_CONTROL, LearnerCommand(command="status"), LearnerStatus, 60.0)
        # answered mid-backlog, not after it (a busy host slows the puts, so how far the learner got by then
        # varies: 1,503 of 2,000 once beside the rest of the suite), and the learner is at work on it
        assert asked.trajectories_consumed < 2000 and asked.trajectories_consumed <= later.trajectories_consumed, (
            asked, later)  # fmt: skip
        # and every put arrived: the learner works off the whole backlog, none dropped on the way
        done = learner_status(session, 2000, timeout=60)  # (3 s here when nothing else runs)
        assert done.trajectories_consumed == 2000 and "awaiting resend 0" in done.message, done
    finally:
        rc, out = stop(learner)
    assert rc == 0, out


def test_the_learner_refuses_unread_past_its_byte_cap_and_tells_the_robot_it_is_busy(services_net, tmp_path):
    """A journaling learner with a 1 MiB cap on what waits: a blocking burst of 0.8 MB trajectories is taken
    one or two at a time, the rest refused unread (counted), and robot tb8 hears a busy receipt; the
    trajectories it took are receipted as usual."""
    from schemas.messages import TrajectoryAck
    from tests.helpers import trajectory, wait_until

    port, session, tokens = services_net
    learner = spawn(["learner", "--algorithm", "reinforce", "--max-held-mib", "1", "--checkpoint-dir",
                     str(tmp_path / "learner")], port)  # fmt: skip
    acks = Collector(session, keys.learner_ack("tb8"), TrajectoryAck)
    try:
        assert tokens.wait(keys.alive("learner", "0"))
        block = zenoh.CongestionControl.BLOCK
        for seq in range(20):
            big = trajectory("tb8", seq, h=10_000).model_copy(update={"run": "r"})  # 0.8 MB each
            session.put(keys.agent_trajectory("tb8"), encode(big), congestion_control=block)
        status = service_drops(session, "learner", "0", "over the byte cap", 1)
        with acks.cond:  # the notice goes out from the learner's main thread, after the job at hand
            wait_until(acks.cond, lambda: any(a.busy for a in acks.items), 20)
        busy = [a for a in acks.items if a.busy]
        assert status.dropped["over the byte cap"] >= 1 and busy, (status, acks.items)
        assert all(a.run == "" and a.applied_through == 0 and not a.seqs for a in busy)
        assert any(a.run == "r" and not a.busy for a in acks.items)  # what it took is receipted as ever
    finally:
        rc, out = stop(learner)
    assert rc == 0, out
