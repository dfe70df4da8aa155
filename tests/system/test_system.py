"""The whole system under the supervisor: cold start gated on liveliness, a training run end to end,
a runtime learner swap, crash restarts with backoff, and a clean stop that leaves no process behind."""

from __future__ import annotations

import io
import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from deploy.supervisor import RestartPolicy, Supervisor
from schemas import keys
from schemas.codec import encode
from schemas.messages import EpisodeMetrics, LearnerCommand, LearnerStatus, StepResult, Trajectory
from services.queries import query
from tests.helpers import Collector, OutputLog, client, endpoint, free_port, service_env, stop

pytestmark = pytest.mark.timeout(240)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def _supervisor(port, **kwargs) -> Supervisor:
    return Supervisor(listen=(endpoint(port),), out=kwargs.pop("out", io.StringIO()), **kwargs)


def _run_in_background(sup: Supervisor, until=None) -> threading.Thread:
    t = threading.Thread(target=sup.run, kwargs={"until": until}, daemon=True)
    t.start()
    return t


def test_training_run_end_to_end_and_clean_stop():
    port = free_port()
    log = io.StringIO()
    sup = _supervisor(port, out=log, robots=("tb0", "tb1"), extra_args={"agent": ["--episodes", "2"]})
    pids, seen = [], []
    try:  # the collectors subscribe on the router before any agent starts: they miss nothing
        watch = lambda router: seen.extend([Collector(router, keys.AGENT_METRICS_ALL, EpisodeMetrics),  # noqa: E731
                                            Collector(router, keys.AGENT_TRAJECTORY_ALL, Trajectory)])  # fmt: skip
        cold = sup.start(on_router=watch)
        assert cold < 30
        metrics, trajectories = seen
        text = log.getvalue()
        # dependency order, each wave gated on tokens: world_control after environment, agent last
        assert text.index("started world_control") > text.index("started environment/tb0")
        assert text.index("started agent/tb0") > text.index("started world_control")
        pids = [c.proc.pid for c in sup.children]
        with client(port) as session:
            runner = _run_in_background(sup, until=lambda: sup.finished("agent"))
            runner.join(timeout=180)
            assert sup.finished("agent"), log.getvalue()[-3000:]
            # both robots ran the five paper tasks twice each
            status = None
            for _ in range(50):
                status = query(session, keys.LEARNER_CONTROL, LearnerCommand(command="status"), LearnerStatus)
                if status.trajectories_consumed == 20:
                    break
                time.sleep(0.1)
    finally:
        sup.stop()
    assert status is not None and status.trajectories_consumed == 20, status
    assert status.consumed_per_robot == {"tb0": 10, "tb1": 10} and "lost 0" in status.message
    assert set(status.tasks_seen) == {1, 2, 3, 4, 5}
    for robot in ("tb0", "tb1"):  # every episode's metrics and trajectory, each once, in order
        assert len([m for m in metrics.items if m.robot == robot and not m.evaluation]) == 10, robot
        assert [t.seq for t in trajectories.items if t.robot == robot] == list(range(10)), robot
    assert {m.robot for m in metrics.items} == {"tb0", "tb1"}
    assert all(not _alive(pid) for pid in pids)
    out = log.getvalue()
    for name in ("environment/tb0", "learner", "agent/tb1", "world_control"):
        assert f"[{name:<13}]" in out  # every line prefixed with its service


def test_runtime_swap_keeps_the_run_going_and_loses_nothing():
    port = free_port()
    sup = _supervisor(
        port,
        extra_args={"agent": ["--episodes", "12", "--user-episodes", "2"], "learner": ["--algorithm", "reinforce"]},
    )
    try:
        sup.start()
        with client(port) as session:
            trajectories = Collector(session, keys.agent_trajectory("tb0"), Trajectory)
            runner = _run_in_background(sup, until=lambda: sup.finished("agent"))
            assert trajectories.wait(15, timeout=60)
            swap = subprocess.run(
                [sys.executable, "-m", "sarl.cli", "learner", "swap", "pg-ella", "--connect", endpoint(port)],
                capture_output=True,
                text=True,
                timeout=60,
                env=service_env(port),
            )
            assert swap.returncode == 0, swap.stderr
            reply = LearnerStatus.model_validate_json(swap.stdout)
            assert reply.active == "pg-ella" and any("reinforce" in c for c in reply.carried_over)
            swapped_at = len(trajectories.items)
            runner.join(timeout=180)
            assert sup.finished("agent")
            status = query(session, keys.LEARNER_CONTROL, LearnerCommand(command="status"), LearnerStatus)
    finally:
        sup.stop()
    sent = trajectories.items
    assert len(sent) == 60 and [t.seq for t in sent] == list(range(60))  # the run went on to the end
    assert status.trajectories_consumed == 60 and "duplicates dropped 0, lost 0" in status.message
    learned_after = [t.policy_algorithm for t in sent[swapped_at + 3 :] if t.policy_source == "learned"]
    assert learned_after and set(learned_after) == {"pg-ella"}  # later policies come from the new algorithm
    assert "reinforce" in {t.policy_algorithm for t in sent[:swapped_at]}


def test_crashed_service_is_restarted_with_backoff_then_given_up():
    port = free_port()
    log = io.StringIO()
    sup = _supervisor(
        port,
        out=log,
        skip=("agent",),
        policy_factory=lambda: RestartPolicy(initial=0.2, maximum=0.4, max_restarts=2, window=60),
    )
    try:
        sup.start()
        learner = next(c for c in sup.children if c.service == "learner")
        runner = _run_in_background(sup)
        for _ in range(2):
            old = learner.proc.pid
            os.kill(old, signal.SIGKILL)
            deadline = time.monotonic() + 30
            while (
                learner.proc.pid == old or not sup.wait_alive({keys.alive("learner", "0")}, 0.1)
            ) and time.monotonic() < deadline:
                time.sleep(0.05)
            assert learner.proc.pid != old, log.getvalue()
            assert sup.wait_alive({keys.alive("learner", "0")}, 20)
        assert learner.restarts == 2
        os.kill(learner.proc.pid, signal.SIGKILL)  # third crash in the window: give up loudly
        runner.join(timeout=60)
        assert not runner.is_alive()
    finally:
        sup.stop()
    text = log.getvalue()
    assert "restarting in 0.2 s" in text and "restarting in 0.4 s" in text
    assert "crashed too often" in text and sup.failure
    assert all(c.proc.poll() is not None for c in sup.children)


def test_hung_service_is_detected_by_its_lease_and_restarted():
    port = free_port()
    log = io.StringIO()
    sup = _supervisor(port, out=log, skip=("agent", "world_control"), hung_after=1.0, startup_grace=1.0)
    try:
        sup.start()
        learner = next(c for c in sup.children if c.service == "learner")
        hung = learner.proc.pid
        runner = _run_in_background(sup)
        os.kill(hung, signal.SIGSTOP)  # alive but silent: only the 1.5 s lease can tell
        deadline = time.monotonic() + 30
        while learner.proc.pid == hung and time.monotonic() < deadline:
            time.sleep(0.1)
        assert learner.proc.pid != hung, log.getvalue()
        assert sup.wait_alive({keys.alive("learner", "0")}, 20)
        assert not _alive(hung)  # killed and reaped
        sup.stop_event.set()
        runner.join(timeout=30)
    finally:
        sup.stop()
    assert "lost its liveliness token" in log.getvalue()


def test_a_hung_agent_that_exits_cleanly_on_the_supervisors_sigterm_is_restarted_not_finished(tmp_path):
    """Found by `sarl bench chaos`: an agent stopped (SIGSTOP) past the hang limit and resumed while the
    supervisor's SIGTERM waited for it exits 0, as on any stop; the supervisor took that for the end of its
    curriculum and the robot's run ended with most of it undone."""
    port, log = free_port(), OutputLog()
    extra = {"agent": ["--episodes", "50", "--state-dir", str(tmp_path / "agent")]}
    sup = _supervisor(port, out=log, hung_after=1.0, startup_grace=1.0, grace=10.0, extra_args=extra)
    try:
        sup.start()
        agent = next(c for c in sup.children if c.service == "agent")
        stopped = agent.proc.pid
        runner = _run_in_background(sup)
        os.kill(stopped, signal.SIGSTOP)
        assert log.wait_for("agent lost its liveliness token", 30), log.getvalue()
        os.kill(stopped, signal.SIGCONT)  # within the SIGTERM's grace: it stops cleanly, exit 0
        assert log.wait_for("agent exited with 0; restarting", 30), log.getvalue()
        assert sup.wait_alive({keys.alive("agent", "tb0")}, 30) and agent.proc.pid != stopped
        assert not sup.finished("agent") and "agent finished" not in log.getvalue()
        sup.stop_event.set()
        runner.join(timeout=30)
    finally:
        sup.stop()


def _running(pid: int) -> bool:
    """True while `pid` runs (a zombie, exited but not yet reaped by its new parent, does not count)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return False


def _sarl_up(port: int) -> tuple[subprocess.Popen, list[str], threading.Event]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "sarl.cli", "up", "--listen", endpoint(port)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    lines: list[str] = []
    ready = threading.Event()

    def read():
        for line in proc.stdout:
            lines.append(line)
            if "all services ready" in line:
                ready.set()

    threading.Thread(target=read, daemon=True).start()
    return proc, lines, ready


def test_sarl_up_stops_everything_on_sigterm():
    port = free_port()
    proc, lines, ready = _sarl_up(port)
    pids: list[int] = []
    try:
        assert ready.wait(60), "".join(lines)
        pids = [int(ln.split("pid ")[1].rstrip(")\n")) for ln in lines if "(pid " in ln]
        assert len(pids) == 4
        proc.send_signal(signal.SIGTERM)
        try:
            assert proc.wait(timeout=30) == 0
        except subprocess.TimeoutExpired:
            raise AssertionError("sarl up did not stop:\n" + "".join(lines)) from None
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        deadline = time.monotonic() + 5
        while any(_alive(p) for p in pids) and time.monotonic() < deadline:
            time.sleep(0.05)  # polling pids that have no event to wait on, with a deadline
        survivors = [p for p in pids if _alive(p)]
        for pid in survivors:  # never leave them behind, even when the test fails
            os.killpg(pid, signal.SIGKILL)
    assert not survivors, "a service outlived the supervisor"
    # reverse start order on the way down: each service is stopped (and waited for) before the one it needs
    started = [ln.split("started ")[1].split(" (pid")[0] for ln in lines if "] started " in ln]
    stopped = [ln.split("stopping ")[1].split(" (pid")[0] for ln in lines if "] stopping " in ln]
    assert len(started) == 4 and stopped == started[::-1], (started, stopped)


def test_sarl_up_killed_leaves_no_orphans_and_a_new_one_starts_clean():
    """kill -9 of the supervisor: every service is gone within its lease (1.5 s) plus 2 s; a new `sarl up`
    then runs one of each, with no twin answering beside it."""
    port = free_port()
    first, lines, ready = _sarl_up(port)
    pids: list[int] = []
    second = None
    try:
        assert ready.wait(60), "".join(lines)
        pids = [int(ln.split("pid ")[1].rstrip(")\n")) for ln in lines if "(pid " in ln]
        assert len(pids) == 4
        first.kill()
        first.wait(timeout=10)
        deadline = time.monotonic() + 3.5
        while any(_running(p) for p in pids) and time.monotonic() < deadline:
            time.sleep(0.05)  # polling pids that have no event to wait on, with a deadline
        orphans = [p for p in pids if _running(p)]
        assert not orphans, f"services outlived a killed supervisor by 3.5 s: {orphans}"

        second, lines2, ready2 = _sarl_up(port)
        assert ready2.wait(60), "".join(lines2)
        with client(port) as session:
            replies = list(
                session.get(keys.LEARNER_CONTROL, payload=encode(LearnerCommand(command="status")), timeout=5)
            )
            assert len(replies) == 1 and replies[0].ok is not None, "exactly one learner must answer"
        assert "already alive" not in "".join(lines2)
        second.send_signal(signal.SIGTERM)
        assert second.wait(timeout=30) == 0, "".join(lines2)
    finally:
        for proc in (first, second):
            if proc is not None and proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
        for pid in pids:  # never leave them behind, even when the test fails
            if _running(pid):
                os.killpg(pid, signal.SIGKILL)


def test_sarl_status_lists_the_services_their_restarts_and_drops():
    port = free_port()
    sup = _supervisor(port, extra_args={"agent": ["--episodes", "50", "--wait"]})
    try:
        sup.start()
        with client(port) as session:  # one drop the environment must report, by cause
            session.put(keys.env_action("tb0"), b"\x93 not an action")
        env = {**service_env(port), "SARL_ZENOH_CONNECT": endpoint(port)}
        done = subprocess.run(
            [sys.executable, "-m", "sarl.cli", "status", "--timeout", "2"], env=env, capture_output=True, text=True
        )
        assert done.returncode == 0, done.stderr
        out = done.stdout
        for name in ("environment/tb0", "world_control/0", "learner/0", "agent/tb0"):
            assert f"{name}" in out and "alive" in out, out
        assert "supervisor (pid" in out and "restarts 0" in out, out
        assert "consumed" in out and "trajectories_sent" in out, out
        assert "env/action 1" in out, out
    finally:
        sup.stop()
    gone = subprocess.run(
        [sys.executable, "-m", "sarl.cli", "status", "--connect", endpoint(port)], capture_output=True, text=True
    )
    assert gone.returncode == 1 and "no zenoh router answers" in gone.stderr, gone.stderr


def test_an_agent_the_supervisor_restarts_resumes_its_run(tmp_path):
    port = free_port()
    log = io.StringIO()
    agent_args = ["--episodes", "4", "--user-episodes", "0", "--state-dir", str(tmp_path)]
    sup = _supervisor(port, out=log, extra_args={"agent": agent_args})
    seen: list[Collector] = []
    try:
        sup.start(on_router=lambda router: seen.append(Collector(router, keys.AGENT_TRAJECTORY_ALL, Trajectory)))
        trajectories = seen[0]
        agent = next(c for c in sup.children if c.service == "agent")
        assert trajectories.wait(5, timeout=60), log.getvalue()
        os.kill(agent.proc.pid, signal.SIGKILL)
        runner = _run_in_background(sup, until=lambda: sup.finished("agent"))
        runner.join(timeout=120)
        assert not runner.is_alive(), log.getvalue()
        assert trajectories.wait(20, timeout=10)
        with client(port) as session:
            status = query(session, keys.LEARNER_CONTROL, LearnerCommand(command="status"), LearnerStatus)
    finally:
        sup.stop()
    assert agent.restarts == 1 and "resuming run" in log.getvalue(), log.getvalue()
    assert len({t.run for t in trajectories.items}) == 1
    assert sorted({t.seq for t in trajectories.items}) == list(range(20))
    assert status.consumed_per_robot["tb0"] == 20 and "lost 0" in status.message, status


def test_teleop_takes_the_robot_from_the_training_agent_and_hands_it_back():
    """Under the supervisor, mid-run, `sarl teleop` from another network namespace (where namespaces
    work; from this host where they do not) drives: the environment gives teleop the robot at once (its
    StepResults say so), the agent abandons the episode in progress and waits, and once teleop is silent
    it trains on; every planned trajectory is sent once and none is a preempted one."""
    from tests.helpers import second_host_or_none

    with second_host_or_none() as host:
        _teleop_takes_over(host)


def _teleop_takes_over(host) -> None:
    port = free_port()
    log = io.StringIO()
    here = endpoint(port) if host is None else endpoint(port, host.robot_ip)
    sup = Supervisor(
        listen=tuple({endpoint(port), here}),
        out=log,
        extra_args={"agent": ["--episodes", "8", "--user-episodes", "0"]},
    )
    seen: list = []
    try:
        sup.start(
            on_router=lambda router: seen.extend(
                [
                    Collector(router, keys.AGENT_TRAJECTORY_ALL, Trajectory),
                    Collector(router, keys.env_state("tb0"), StepResult),
                ]
            )
        )
        trajectories, states = seen
        if host is not None:
            host.assert_apart(port)  # teleop below drives from another network stack
        runner = _run_in_background(sup, until=lambda: sup.finished("agent"))
        assert trajectories.wait(3, timeout=60), log.getvalue()
        argv = [sys.executable, "-m", "sarl.cli", "teleop", "--keys", "i" * 15]
        # A takeover that lands between two episodes preempts none (the agent only waits), so teleop tries
        # again while the curriculum (40 episodes) runs, up to three times, until one lands mid-episode.
        for _ in range(3):
            command = [*argv, "--connect", here]
            teleop = subprocess.run(
                command if host is None else host.command(command),
                env=service_env(port),
                capture_output=True,
                text=True,
                timeout=60,
                stdin=subprocess.DEVNULL,
            )
            assert teleop.returncode == 0, teleop.stdout + teleop.stderr
            if "preempted" in log.getvalue() or not runner.is_alive():
                break
        runner.join(timeout=150)
        assert not runner.is_alive() and sup.failure is None, log.getvalue()
    finally:
        sup.stop()
    text = log.getvalue()
    assert "teleop took the robot over" in text and "the robot is the agent's again" in text, text
    assert "preempted" in text and "abandoned, not sent" in text, text
    driven = [s for s in states.items if s.controlled_by == "teleop"]
    assert len(driven) >= 5 and max(s.applied_linear for s in driven) > 0.1
    assert sorted({t.seq for t in trajectories.items}) == list(range(40))
    assert not [t for t in trajectories.items if t.truncation_reason == "preempted"]
    assert "exited with 3" not in text, text


def test_the_recording_profile_records_what_teleop_drives_and_sarl_up_trains_from_it(tmp_path):
    """`sarl up --teleop` (environment in real time, no agent), `sarl teleop --record` from this host and,
    where namespaces work, from another one; then `sarl up --demos` trains from the recording."""
    from tests.helpers import Lines, second_host_or_none

    port = free_port()
    record = tmp_path / "demos.msgpack"
    with second_host_or_none() as host:
        here = endpoint(port) if host is None else endpoint(port, host.robot_ip)
        listen = ",".join({endpoint(port), here})
        up = subprocess.Popen(
            [sys.executable, "-m", "sarl.cli", "up", "--teleop", "--no-learner", "--listen", listen],
            env=service_env(port),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
        )
        lines = Lines(up)
        try:
            assert lines.wait("all services ready", timeout=60), lines.text
            assert "started agent" not in lines.text
            if host is not None:
                host.assert_apart(port)  # "there" below is another network stack
            for where, name in (("here", "near"), ("there", "far"))[: 1 if host is None else 2]:
                argv = [sys.executable, "-m", "sarl.cli", "teleop", "--keys", "iiiiijjjiiik", "--record"]
                argv += [str(tmp_path / f"{name}.msgpack"), "--connect", here]
                teleop = subprocess.run(
                    host.command(argv) if where == "there" else argv,
                    env=service_env(port),
                    capture_output=True,
                    text=True,
                    timeout=60,
                    stdin=subprocess.DEVNULL,
                )
                assert teleop.returncode == 0, (where, teleop.stdout + teleop.stderr)
        finally:
            rc, out = stop(up, signal.SIGINT, timeout=30)
        assert rc == 0, out
    from services.demonstrations import load_demonstrations

    near = load_demonstrations(tmp_path / "near.msgpack")
    assert len(near) == 1 and 0 in near[0].action_indices
    if host is not None:
        far = load_demonstrations(tmp_path / "far.msgpack")
        assert len(far) == 1 and 1 in far[0].action_indices
    (tmp_path / "near.msgpack").rename(record)
    log = io.StringIO()
    agent = ["--episodes", "2", "--user-episodes", "1", "--demos", str(record)]
    sup = _supervisor(port, out=log, extra_args={"agent": agent})
    try:
        sup.start()
        runner = _run_in_background(sup, until=lambda: sup.finished("agent"))
        runner.join(timeout=120)
        assert not runner.is_alive() and sup.failure is None, log.getvalue()
        with client(port) as session:
            status = query(session, keys.LEARNER_CONTROL, LearnerCommand(command="status"), LearnerStatus)
    finally:
        sup.stop()
    assert status.trajectories_consumed == 10, status
