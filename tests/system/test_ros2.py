"""sarl on ROS 2 (docs/ros2.md), with a real ROS 2 (the ros2 extra) in processes of its own: a plain rclpy
node sees every step of a robot that `sarl up --ros2` runs, and a node publishing Twist drives it. Each test
runs on a ROS_DOMAIN_ID of its own, with discovery on this host only, so that the suite's workers do not
hear each other."""

from __future__ import annotations

import io
import itertools
import json
import math
import os
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from deploy.supervisor import Supervisor
from schemas import keys
from schemas.messages import EpisodeMetrics, StepResult, Trajectory
from tests.helpers import (
    Collector,
    Lines,
    OutputLog,
    endpoint,
    free_port,
    require_extra,
    router,
    service_drops,
    service_env,
    spawn,
    step_result,
    stop,
)

require_extra("rclpy", "ros2")

NODES = Path(__file__).parents[1] / "ros2_nodes"


_DOMAINS = itertools.count()


def ros_env(port: int) -> dict[str, str]:
    """A ROS 2 domain of this test's own, found on this host only. The id is this test worker's (xdist's
    gw0, gw1, ...: 70 ids each, within ROS 2's 0-232) and the port's, which no other running test holds."""
    worker = int(os.environ.get("PYTEST_XDIST_WORKER", "gw0").removeprefix("gw") or 0) % 3
    domain = _DOMAIN_IDS.setdefault(port, 1 + 70 * worker + next(_DOMAINS) % 70)
    return {**os.environ, "ROS_DOMAIN_ID": str(domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}


_DOMAIN_IDS: dict[int, int] = {}  # port -> its domain (asked again for the same run, the same domain)


def _curriculum(tmp_path: Path, episodes: int) -> Path:
    path = tmp_path / "curriculum.json"
    stage = {"tasks": [1], "episodes_per_task": episodes, "policy": "user"}
    path.write_text(json.dumps({"stages": [stage], "default_algorithm": "reinforce"}))
    return path


def _system(port: int, extra_args: dict | None = None, **kwargs) -> tuple[Supervisor, io.StringIO]:
    log = io.StringIO()
    extra = {"ros2_bridge/tb0": ["--clock"], **(extra_args or {})}
    sup = Supervisor(listen=(endpoint(port),), out=log, env=ros_env(port), enable=("ros2_bridge",), extra_args=extra,
                     **kwargs)  # fmt: skip
    return sup, log


def test_a_ros2_node_sees_every_step_of_a_sarl_robot_with_either_qos(tmp_path):
    """`sarl up --ros2`: an rclpy node subscribed to /tb0/odom with the default QoS hears every StepResult's
    pose, equal within float precision and in order; one with `qos_profile_sensor_data` hears them too."""
    port = free_port()
    sup, log = _system(port, skip=("agent",))
    node = [sys.executable, str(NODES / "odom_listener.py"), "/tb0/odom", str(tmp_path / "heard.json")]
    listener = subprocess.Popen(node, env=ros_env(port), stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    seen: list = []
    try:
        sup.start(on_router=lambda router: seen.append(Collector(router, keys.env_state("tb0"), StepResult)))
        lines = Lines(listener)
        assert lines.wait("ready", timeout=60), log.getvalue() + lines.text
        agent = spawn(["agent", "--robot", "tb0", "--curriculum",
                       str(_curriculum(tmp_path, 3)), "--sync"], port)  # fmt: skip
        assert agent.wait(timeout=120) == 0, stop(agent)[1]
        results = seen[0]
        heard = _heard(listener, len(results.items), tmp_path / "heard.json")
    finally:
        _ended(listener)
        sup.stop()
    steps = results.items
    assert len(steps) > 30 and len(heard["default"]) == len(steps), (len(heard["default"]), len(steps))
    for (_, _, x, y, qz, qw), s in zip(heard["default"], steps, strict=True):
        pose = s.observation.pose
        assert (x, y) == pytest.approx((pose.x, pose.y), abs=1e-12)
        assert 2 * math.atan2(qz, qw) == pytest.approx(pose.yaw, abs=1e-9)
    assert len(heard["sensor_data"]) >= 0.9 * len(steps)  # best effort: received, and nearly all of them
    stamps = [sec * 10**9 + ns for sec, ns, *_ in heard["default"]]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)  # the robot's clock only grows


def _heard(listener: subprocess.Popen, n: int, out: Path) -> dict:
    """Tell the odometry listener to stop once it has heard `n` messages; what it heard."""
    listener.stdin.write(f"{n}\n")
    listener.stdin.flush()
    assert listener.wait(timeout=30) == 0
    return json.loads(out.read_text())


def _ended(proc: subprocess.Popen) -> None:
    if proc.poll() is None:  # (a test that failed before telling it to stop)
        proc.kill()
        proc.wait(timeout=10)


def _drive(port: int, linear: float, count: int, qos: str, *extra: str) -> None:
    driver = subprocess.run([sys.executable, str(NODES / "twist_driver.py"), "/tb0/cmd_vel", str(linear), "0.0",
                             str(count), qos, *extra], env=ros_env(port), capture_output=True, text=True,
                            timeout=60)  # fmt: skip
    assert driver.returncode == 0 and "sent" in driver.stdout, driver.stdout + driver.stderr


def test_a_ros2_node_publishing_twist_drives_the_robot_and_the_agent_gets_it_back(tmp_path):
    """Mid-run, an rclpy node publishing Twist on /tb0/cmd_vel (the default QoS, then sensor_data) takes tb0
    from the training agent through the environment's mux: the robot moves as commanded, forward then
    backward; a NaN command is counted and never applied; once the node is silent past the dead-man the
    agent has the robot again and finishes its curriculum."""
    port = free_port()
    sup, log = _system(port, extra_args={"agent": ["--curriculum", str(_curriculum(tmp_path, 30))]})
    seen: list = []
    try:
        sup.start(on_router=lambda router: seen.append((router, Collector(router, keys.env_state("tb0"), StepResult))))
        router, states = seen[0]
        assert states.wait(50, timeout=60), log.getvalue()
        _drive(port, 0.3, 30, "default", "--nan")
        _drive(port, -0.2, 30, "sensor_data")
        status = service_drops(router, "ros2_bridge", "tb0", "ros2 cmd_vel", at_least=1)
        sup.run(until=lambda: sup.finished("agent"))
        assert sup.failure is None, log.getvalue()
    finally:
        sup.stop()
    assert status.dropped.get("ros2 cmd_vel") == 1 and status.figures["commands"] == 60, status
    driven = [s for s in states.items if s.controlled_by == "teleop"]
    forward = [s for s in driven if s.applied_linear == pytest.approx(0.3)]
    backward = [s for s in driven if s.applied_linear == pytest.approx(-0.2)]
    assert len(forward) >= 10 and len(backward) >= 10, [s.applied_linear for s in driven]
    for phase, sign in ((forward, 1), (backward, -1)):  # the pose moves along the heading, as commanded
        moved = 0.0  # (step by step within an episode: teleop's episodes restart at a new start as they end)
        for s0, s1 in itertools.pairwise(phase):
            if (s1.episode, s1.step) == (s0.episode, s0.step + 1):
                a, b = s0.observation.pose, s1.observation.pose
                moved += (b.x - a.x) * math.cos(a.yaw) + (b.y - a.y) * math.sin(a.yaw)
        assert sign * moved > 0.1, moved
    assert all(math.isfinite(s.applied_linear) for s in states.items)
    text = log.getvalue()
    assert "teleop took the robot over" in text and "the robot is the agent's again" in text, text
    last_teleop = max(i for i, s in enumerate(states.items) if s.controlled_by == "teleop")
    assert any(s.controlled_by == "agent" for s in states.items[last_teleop:])  # trained on after it


def test_the_bridges_frames_become_rclpy_messages_field_for_field_and_no_extra_is_one_line():
    """What `frames.py` makes (markers with a patch, odometry, the clock) as rclpy messages; and without
    the extra, `sarl ros2` and `sarl up --ros2` say so in one line and exit 2."""
    from schemas.messages import TaskSpec, TerrainPatch
    from services.ros2.frames import BridgeFrames
    from services.ros2.messages import to_ros

    frames = BridgeFrames("tb0", 10, clock=True)
    patch = TerrainPatch(x_min=0, y_min=0, x_max=1, y_max=1, mu1=0.5, mu2=0.5)
    frames.on_world(TaskSpec(index=3, name="t", mu1=1.0, mu2=1.0, patches=(patch,)))
    out = {m.topic: m for m in frames.on_step(step_result(0, 1.0)) + frames.on_step(step_result(1, 1.25))}
    markers = to_ros(out["/tb0/markers"].datatype, out["/tb0/markers"].message)
    assert [m.ns for m in markers.markers] == ["arena", "target", "patches"] and len(markers.markers[0].points) == 5
    assert markers.markers[2].scale.x == 1.0 and markers.markers[2].color.a == pytest.approx(0.6)
    odom = to_ros(out["/tb0/odom"].datatype, out["/tb0/odom"].message)
    assert (odom.pose.pose.position.x, odom.header.frame_id, odom.child_frame_id) == (1.25, "tb0/odom", "tb0/base_link")
    clock = to_ros(out["/clock"].datatype, out["/clock"].message)
    assert (clock.clock.sec, clock.clock.nanosec) == (0, 100_000_000)
    for argv in ("['ros2']", "['up', '--ros2']"):
        code = f"import sys; sys.modules['rclpy'] = None; from sarl.cli import main; sys.exit(main({argv}))"
        run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
        assert run.returncode == 2 and run.stderr.count("\n") == 1 and "pip install 'sarl[ros2]'" in run.stderr, run


def _train(port: int, curriculum: Path, backend: str, out: dict) -> None:
    """Task 3 trained by PGPE from θ_u through one supervised system, on `backend`; its trajectories and
    metrics into `out`."""
    extra = {"agent": ["--curriculum", str(curriculum), "--sync"],
             "learner": ["--algorithm", "pgpe", "--set", "pgpe.initial=user"]}  # fmt: skip
    if backend == "ros2":
        extra["environment"] = ["--backend", "ros2"]
    log = io.StringIO()
    sup = Supervisor(listen=(endpoint(port),), out=log, env=ros_env(port), extra_args=extra)
    seen: list = []
    try:
        sup.start(
            on_router=lambda r: seen.extend(
                (
                    Collector(r, keys.AGENT_TRAJECTORY_ALL, Trajectory),
                    Collector(r, keys.agent_metrics("tb0"), EpisodeMetrics),
                )
            )
        )
        sup.run(until=lambda: sup.finished("agent"))
        out.update(failure=sup.failure, log=log.getvalue())
    finally:
        sup.stop()
    out.update(trajectories=sorted(seen[0].items, key=lambda t: t.seq), metrics=seen[1].items)


def test_training_through_ros2_equals_the_native_backend_and_learns_task_3(tmp_path):
    """A separate-process ROS 2 robot (sarl's pybullet TurtleBot in an rclpy node, stepping once per Twist,
    with a reset service: `services.ros2.standin`) is trained through `sarl environment --backend ros2` by
    the unchanged agent and learner, under --sync, beside the same run on the native backend: the
    trajectories are equal to the last bit (the issue asks 1e-9) with identical successes, and PGPE takes
    task 3 from θ_u's 10% to at least 90% of 10 held-out starts on both."""
    path = tmp_path / "curriculum.json"
    stage = {"tasks": [3], "episodes_per_task": 30, "policy": "learned", "evaluate": 10, "evaluate_user": False}
    path.write_text(json.dumps({"stages": [stage], "default_algorithm": "pgpe"}))
    native_port, ros_port = free_port(), free_port()
    command = [sys.executable, "-m", "services.ros2.standin", "--robot", "tb0"]
    standin = subprocess.Popen(
        command, env=ros_env(ros_port), stdout=subprocess.PIPE, text=True, start_new_session=True
    )
    runs: dict[str, dict] = {"native": {}, "ros2": {}}
    try:
        assert Lines(standin).wait("stand-in robot /tb0/sim up", timeout=60)
        plan = (("native", native_port, "pybullet"), ("ros2", ros_port, "ros2"))
        threads = [
            threading.Thread(target=_train, args=(port, path, backend, runs[name])) for name, port, backend in plan
        ]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=280)
    finally:
        stop(standin)
    for name, run in runs.items():
        assert run.get("failure") is None and len(run.get("trajectories", [])) == 30, (name, run.get("log", "")[-3000:])
    native, ros = runs["native"]["trajectories"], runs["ros2"]["trajectories"]
    for a, b in zip(native, ros, strict=True):
        assert a.states.shape == b.states.shape and a.success == b.success, a.seq
        for field in ("states", "actions", "rewards", "readings"):  # (the issue asks 1e-9; it is the same floats)
            assert np.array_equal(getattr(a, field), getattr(b, field)), (a.seq, field)
    for run in runs.values():
        rate = {p: np.mean([m.success for m in run["metrics"] if m.evaluation == p]) for p in ("start", "end")}
        assert rate["start"] <= 0.2 and rate["end"] >= 0.9, rate


def test_a_robot_placed_by_hand_holds_the_reset_until_its_operator_says_and_runs_with_its_own_physics(tmp_path):
    """A ROS 2 robot without a simulator's reset (the stand-in as a real robot: `--hand-placed`, real time):
    the agent's reset is held, not failed, while the operator has not placed the robot; once they call
    /tb0/sarl/placed the episode runs, and the environment says the robot takes none of task 3's physics."""
    path = tmp_path / "curriculum.json"
    stage = {"tasks": [3], "episodes_per_task": 1, "policy": "user"}
    path.write_text(json.dumps({"stages": [stage], "default_algorithm": "reinforce", "max_steps": 10}))
    port = free_port()
    command = [sys.executable, "-m", "services.ros2.standin", "--robot", "tb0", "--hand-placed"]
    standin = subprocess.Popen(command, env=ros_env(port), stdout=subprocess.PIPE, text=True, start_new_session=True)
    log = OutputLog()
    extra = {"agent": ["--curriculum", str(path)], "environment": ["--backend", "ros2", "--ros2-pace", "realtime"]}
    sup = Supervisor(listen=(endpoint(port),), out=log, env=ros_env(port), extra_args=extra)
    seen: list = []
    try:
        assert Lines(standin).wait("stand-in robot /tb0/sim up", timeout=60)
        sup.start(on_router=lambda r: seen.append(Collector(r, keys.AGENT_TRAJECTORY_ALL, Trajectory)))
        assert log.wait_for("reset held", timeout=60), log.getvalue()
        assert not seen[0].items and not sup.finished("agent")  # held: no episode, and nothing failed
        operator = subprocess.run([sys.executable, str(NODES / "call_trigger.py"), "/tb0/sarl/placed"],
                                  env=ros_env(port), capture_output=True, text=True, timeout=60)  # fmt: skip
        assert "success=True" in operator.stdout, operator.stdout + operator.stderr
        sup.run(until=lambda: sup.finished("agent"))
        assert sup.failure is None, log.getvalue()
    finally:
        sup.stop()
        stop(standin)
    assert len(seen[0].items) == 1 and seen[0].items[0].horizon == 10
    text = log.getvalue()
    assert text.count("sarl.environment: reset held") == 1, text  # said once, however often the agent asks
    assert "task 3: the robot does not take friction; it runs with its own" in text, text
    assert "terminate called" not in text, text  # rclpy's thread stopped before the process ended


def test_no_robot_fails_the_environment_in_one_line_naming_the_topics(tmp_path):
    """`sarl environment --backend ros2` with no robot on its domain: one line naming both topics, exit 1
    (which the supervisor restarts, as for a router not up yet), within the 10 s it waits."""
    port = free_port()
    with router(port):
        command = [sys.executable, "-m", "sarl.cli", "environment", "--backend", "ros2"]
        env = {**ros_env(port), **service_env(port)}
        run = subprocess.run(command, env=env, capture_output=True, text=True, timeout=60)
    rc, out = run.returncode, run.stdout + run.stderr
    assert rc == 1, out
    lines = [ln for ln in out.splitlines() if "no robot" in ln]
    assert len(lines) == 1 and "/tb0/odom" in lines[0] and "/tb0/cmd_vel" in lines[0] and "(waited 10 s)" in lines[0], (
        out
    )


def test_a_topic_of_another_type_is_refused_naming_both_types():
    """A node publishing geometry_msgs/PoseStamped on /tb0/odom: the environment refuses it in one line
    naming both types, with the exit status of a configuration no restart mends."""
    from services.runtime import EXIT_UNMENDABLE

    port = free_port()
    wrong = subprocess.Popen([sys.executable, str(NODES / "wrong_odom.py"), "/tb0", "type"], env=ros_env(port),
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert Lines(wrong).wait("up", timeout=60)
        with router(port):
            command = [sys.executable, "-m", "services.environment", "--backend", "ros2"]
            run = subprocess.run(command, env={**ros_env(port), **service_env(port)}, capture_output=True, text=True,
                                 timeout=60)  # fmt: skip
    finally:
        wrong.stdin.close()
        wrong.wait(timeout=30)
    out = run.stdout + run.stderr
    assert run.returncode == EXIT_UNMENDABLE, out
    assert "/tb0/odom carries geometry_msgs/msg/PoseStamped, not nav_msgs/msg/Odometry" in out, out


def test_an_odometry_that_is_not_finite_is_dropped_and_counted_never_used():
    """A robot whose every other Odometry holds a NaN: the environment takes the finite ones and counts the
    others (`sarl status`: odometry_refused), and keeps serving."""
    port = free_port()
    robot = subprocess.Popen([sys.executable, str(NODES / "wrong_odom.py"), "/tb0", "nan"], env=ros_env(port),
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert Lines(robot).wait("up", timeout=60)
        with router(port) as session:
            env = subprocess.Popen([sys.executable, "-m", "services.environment", "--backend", "ros2"],
                                   env={**ros_env(port), **service_env(port)}, start_new_session=True,
                                   stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)  # fmt: skip
            try:
                status = _figures_once(session, lambda f: f.get("odometry_refused", 0) >= 3 and f["odometry"] >= 3)
            finally:
                rc, out = stop(env)
    finally:
        robot.stdin.close()
        robot.wait(timeout=30)
    assert status is not None and rc == 0, out  # and it stopped cleanly, still serving
    assert "dropped an Odometry on /tb0/odom with a value that is not finite" in out, out


def _figures_once(session, ready, timeout: float = 30.0):
    """The environment's status figures once `ready(figures)` holds (None after `timeout` s)."""
    import time

    from schemas.messages import ServiceStatus
    from services.queries import QueryError, query

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            figures = query(session, keys.service_status("environment", "tb0"), None, ServiceStatus, 2.0).figures
        except QueryError:  # not up yet
            figures = {}
        if figures and ready(figures):
            return figures
        time.sleep(0.2)
    return None


def test_the_bridge_runs_under_the_secure_profile_with_its_own_identity(secrets, tmp_path):
    """`sarl up --secure --ros2`: the bridge connects as ros2_bridge.tb0 (which may use tb0's keys only,
    tests/system/test_security.py), and a plain rclpy node hears tb0's odometry through it."""
    from deploy.secure import SecureProfile
    from tests.helpers import tls

    port = free_port()
    profile = SecureProfile(secrets, (tls(port),))
    log = OutputLog()  # (30 episodes: the run outlasts the listener's start)
    sup = Supervisor(robots=("tb0",), out=log, env=ros_env(port), secure=profile, enable=("ros2_bridge",),
                     extra_args={"agent": ["--curriculum", str(_curriculum(tmp_path, 30))]})  # fmt: skip
    node = [sys.executable, str(NODES / "odom_listener.py"), "/tb0/odom", str(tmp_path / "heard.json")]
    listener = subprocess.Popen(node, env=ros_env(port), stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        sup.start()
        assert keys.alive("ros2_bridge", "tb0") in sup.alive, log.getvalue()
        assert Lines(listener).wait("ready", timeout=60), log.getvalue()
        heard = _heard(listener, 1, tmp_path / "heard.json")  # one message is enough: it came through the router
    finally:
        _ended(listener)
        sup.stop()
    assert heard["default"], log.getvalue()
    assert "ros2_bridge" in log.getvalue() and "refused" not in log.getvalue().lower(), log.getvalue()
