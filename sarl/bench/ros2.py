"""`sarl bench ros2`: what ROS 2 costs sarl, measured side by side in one run (docs/ros2.md; the ros2 extra).

1. The backend: control steps per second of the environment's core on pybullet, beside the same core
   driving the stand-in ROS 2 robot in another process (`--backend ros2 --ros2-pace lockstep`: a Twist
   out and an Odometry back per step), in alternating blocks of the same episodes.
2. The bridge: per StepResult of a lockstep run over zenoh (the environment service, the agent's rollout
   from this process), the time from its arrival at a zenoh subscriber of this process to the arrival of
   its /R/odom at an rclpy subscriber of this process (median, p99): what the bridge adds.
3. A stalled ROS 2 subscriber: the lockstep rate with the bridge running and nobody on ROS 2, beside the
   same with a reliable subscriber to /R/odom that never takes a message, in alternating rounds (the
   bridge must not hold sarl's loop up: within 5%), and without the bridge at all.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import threading
import time

import numpy as np

from sarl.bench.lockstep import DEFAULT_VARIANT, ROBOT, VARIANTS, remote_env, steps_of
from sarl.bench.timing import interleaved, median
from schemas import keys
from services.environment.core import RescueEnvCore
from services.environment.lockstep import LockstepEnv
from services.world_control.tasks import paper_task

#: The lockstep rate with a stalled ROS 2 subscriber against without one (issue 39).
STALL_TARGET = 0.95
STALLED = """
import sys, time, rclpy
from rclpy.node import Node
from nav_msgs.msg import Odometry
rclpy.init()
node = Node("stalled")
node.create_subscription(Odometry, sys.argv[1], lambda m: None, 10)
print("up", flush=True)
time.sleep(3600)  # never spins: its reader's history fills and stays full
"""


def _ros_env() -> dict[str, str]:
    return {**os.environ, "ROS_DOMAIN_ID": str(100 + os.getpid() % 100), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}


@contextlib.contextmanager
def _process(argv: list[str], ready: str, env: dict[str, str], timeout: float = 60.0):
    """A child process, once a line of its output holds `ready`; its output is read on (and dropped) so that
    it never blocks on a full pipe."""
    proc = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    up = threading.Event()

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            if ready in line:
                up.set()

    threading.Thread(target=read, daemon=True).start()
    try:
        if not up.wait(timeout):
            raise RuntimeError(f"{' '.join(argv[:4])} did not say {ready!r} within {timeout:g} s")
        yield proc
    finally:  # (rclpy takes SIGTERM for a shutdown of its own, which a node that never spins never sees)
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=20)


def backend(steps: int, rounds: int) -> dict:
    from services.ros2.robot_link import Ros2Robot

    os.environ.update(_ros_env())
    standin = [sys.executable, "-m", "services.ros2.standin", "--robot", ROBOT]
    with _process(standin, "up", _ros_env()):
        native = LockstepEnv(RescueEnvCore(task=paper_task(1)), ROBOT)
        ros = LockstepEnv(RescueEnvCore(task=paper_task(1), sim=Ros2Robot(ROBOT, 10)), ROBOT)
        try:
            count = [0]
            steps_of(ros, 50, np.random.default_rng(99), count)  # warm-up
            rng_n, rng_r = np.random.default_rng(0), np.random.default_rng(0)  # the same episodes both ways
            runs = interleaved(rounds, {"native": lambda: steps_of(native, steps, rng_n, count),
                                        "ros2": lambda: steps_of(ros, steps, rng_r, count)})  # fmt: skip
        finally:
            native.core.close()
            ros.core.close()
    ratios = [r / n for r, n in zip(runs["ros2"], runs["native"], strict=True)]
    return {"native_steps_per_s": median(runs["native"]), "ros2_steps_per_s": median(runs["ros2"]),
            "ratio": median(ratios), "ratio_min": min(ratios), "ratio_max": max(ratios)}  # fmt: skip


def bridge(steps: int, rounds: int) -> dict:
    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.node import Node

    variant = next(v for v in VARIANTS if v.name == DEFAULT_VARIANT)
    env = _ros_env()
    os.environ.update(env)
    with remote_env(variant) as remote:
        endpoint = remote.rt.session_config.connect[0]
        count = [0]
        bridge_argv = [sys.executable, "-m", "services.ros2", "--robot", ROBOT, "--connect", endpoint]
        # (1) bare, (2) with the bridge, measured round by round
        no_bridge = [steps_of(remote, steps, np.random.default_rng(r), count) for r in range(rounds)]
        with _process(bridge_argv, "ready", {**env, "SARL_ZENOH_CONNECT": endpoint}):
            zenoh_times: list[float] = []
            heard = remote.rt.session.declare_subscriber(
                keys.env_state(ROBOT), lambda s: zenoh_times.append(time.perf_counter())
            )
            rclpy.init()
            node = Node("bench_listener")
            ros_times: list[float] = []
            node.create_subscription(Odometry, f"/{ROBOT}/odom", lambda m: ros_times.append(time.perf_counter()), 1000)
            spinning = threading.Event()

            def spin() -> None:
                while not spinning.is_set():
                    rclpy.spin_once(node, timeout_sec=0.05)

            spinner = threading.Thread(target=spin, daemon=True)
            spinner.start()
            deadline = time.monotonic() + 30
            while node.count_publishers(f"/{ROBOT}/odom") == 0 and time.monotonic() < deadline:
                time.sleep(0.05)
            zenoh_times.clear(), ros_times.clear()
            steps_of(remote, steps, np.random.default_rng(7), count)
            end = time.monotonic() + 5
            while len(ros_times) < len(zenoh_times) and time.monotonic() < end:
                time.sleep(0.05)
            spinning.set()
            spinner.join()
            heard.undeclare()
            n, missing = min(len(zenoh_times), len(ros_times)), len(zenoh_times) - len(ros_times)
            added = np.array(ros_times[:n]) - np.array(zenoh_times[:n])
            node.destroy_node()
            rclpy.shutdown()
            stall = _stalled(remote, steps, rounds, count, env)
    return {"messages": int(n), "missing": missing,
            "added_median_ms": 1e3 * float(np.median(added)), "added_p99_ms": 1e3 * float(np.percentile(added, 99)),
            "no_bridge_steps_per_s": median(no_bridge), **stall}  # fmt: skip


def _stalled(remote, steps: int, rounds: int, count: list[int], env: dict[str, str]) -> dict:
    """Round by round: the lockstep rate with the bridge and nobody on ROS 2, then with a stalled subscriber."""
    runs: dict[str, list[float]] = {"bridge": [], "stalled": []}
    for r in range(rounds):
        runs["bridge"].append(steps_of(remote, steps, np.random.default_rng(100 + r), count))
        with _process([sys.executable, "-c", STALLED, f"/{ROBOT}/odom"], "up", env):
            time.sleep(1.0)  # discovery: the bridge's writer has matched the stalled reader before the block
            runs["stalled"].append(steps_of(remote, steps, np.random.default_rng(100 + r), count))
    ratios = [s / b for s, b in zip(runs["stalled"], runs["bridge"], strict=True)]
    return {"bridge_steps_per_s": median(runs["bridge"]), "stalled_steps_per_s": median(runs["stalled"]),
            "stalled_ratio": median(ratios), "stalled_holds": median(ratios) >= STALL_TARGET}  # fmt: skip


def run(steps: int = 600, rounds: int = 5) -> dict:
    from services.ros2.main import MISSING, load_rclpy, ros2_available

    if not ros2_available():
        raise ValueError(f"sarl bench ros2: {MISSING}")
    load_rclpy()
    return {"backend": backend(steps, rounds), "bridge": bridge(steps, rounds)}


def report(f: dict) -> str:
    b, g = f["backend"], f["bridge"]
    return "\n".join([
        "sarl bench ros2 (docs/ros2.md)",
        f"backend: {b['ros2_steps_per_s']:.0f} control steps/s through the ROS 2 stand-in, "
        f"{b['native_steps_per_s']:.0f} on pybullet in process: ratio {b['ratio']:.3f} "
        f"({b['ratio_min']:.3f}-{b['ratio_max']:.3f})",
        f"bridge: adds {g['added_median_ms']:.2f} ms median, {g['added_p99_ms']:.2f} ms p99 from zenoh to /R/odom "
        f"({g['messages']} messages, {g['missing']} missing)",
        f"lockstep over zenoh: {g['no_bridge_steps_per_s']:.0f} steps/s without the bridge, "
        f"{g['bridge_steps_per_s']:.0f} with it, {g['stalled_steps_per_s']:.0f} with a stalled ROS 2 subscriber: "
        f"ratio {g['stalled_ratio']:.3f} "
        f"({'holds' if g['stalled_holds'] else 'MISSES'} >= {STALL_TARGET})",
    ])  # fmt: skip
