"""A ROS 2 robot that is sarl's own pybullet TurtleBot, standing in for a simulator (docs/ros2.md, "Your
robot as a sarl environment"): `python -m services.ros2.standin --robot R`.

It is an rclpy node `/R/sim` that speaks only ROS 2: it takes `/R/cmd_vel` (geometry_msgs/Twist) and
publishes `/R/odom` (nav_msgs/Odometry); it steps its simulation one control period per Twist and answers
each with one Odometry (so `sarl environment --backend ros2 --ros2-pace lockstep` drives it in lockstep).
Its parameters `task` (a TaskSpec as JSON), `start` ([x, y, yaw]) and `target` ([x, y]), and its
std_srvs/Trigger `/R/sim/reset`, place the robot and build the task's world (friction, patches,
obstacles, payload: the physical factors it applies, named in the reply). The task's other factors
(latency, wheel gains, the sensors') are the environment's to apply, as on any robot.

With `--hand-placed` it stands in for a real robot instead: no reset service (an operator places it), and it
runs in real time, a control period per tick of its own clock with the newest command (zero once the
commands are 0.5 s old), publishing an Odometry each tick.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import threading
import time

from schemas.messages import TaskSpec
from services.environment import robot
from services.environment.config import EnvConfig
from services.ros2.main import load_rclpy
from services.ros2.names import RosNameError, namespaces
from services.ros2.robot_link import physical_factors

#: s after which a hand-placed stand-in's command is zero (a real robot's dead-man)
COMMAND_TIMEOUT = 0.5


class StandIn:
    def __init__(self, namespace: str, config: EnvConfig, hand_placed: bool = False):
        import rclpy
        from geometry_msgs.msg import Twist
        from nav_msgs.msg import Odometry
        from rclpy.node import Node
        from std_srvs.srv import Trigger

        from services.environment.sim import TurtleBotSim

        rclpy.init(signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self.ns, self.sim, self.steps = namespace, TurtleBotSim(config), 0
        self.period_ns = 1_000_000_000 // config.control_hz
        self.node = Node("sim", namespace=f"/{namespace}")
        self.node.declare_parameter("task", "")
        self.node.declare_parameter("start", [0.0, 0.0, 0.0])
        self.node.declare_parameter("target", [1.0, 0.0])
        self._odom_type = Odometry
        self._odom = self.node.create_publisher(Odometry, f"/{namespace}/odom", 10)
        self.node.create_subscription(Twist, f"/{namespace}/cmd_vel", self._on_twist, 10)
        self.command, self.commanded = (0.0, 0.0), 0.0  # hand-placed: the newest command, its time.monotonic()
        if hand_placed:
            self.sim.build(TaskSpec(index=1, name="default", mu1=100, mu2=50), (0.0, 0.0, 0.0), (1.0, 0.0))
            self.node.create_timer(1.0 / config.control_hz, self._tick)
        else:
            self.node.create_service(Trigger, "~/reset", self._on_reset)
        self.hand_placed = hand_placed

    def _on_reset(self, request, response):
        try:
            text = self.node.get_parameter("task").value
            task = TaskSpec.model_validate_json(text) if text else TaskSpec(index=1, name="default", mu1=100, mu2=50)
            start = tuple(float(v) for v in self.node.get_parameter("start").value)
            target = tuple(float(v) for v in self.node.get_parameter("target").value)
            self.sim.build(task, start, target)  # type: ignore[arg-type]
        except (ValueError, RuntimeError) as exc:
            response.success, response.message = False, f"{type(exc).__name__}: {exc}"
            return response
        self._publish(0.0, 0.0)
        response.success, response.message = True, json.dumps({"applied": physical_factors(task)})
        return response

    def _on_twist(self, msg) -> None:
        if not self.sim.built or not (math.isfinite(msg.linear.x) and math.isfinite(msg.angular.z)):
            return
        if self.hand_placed:  # driven by its own clock (`_tick`)
            self.command, self.commanded = (msg.linear.x, msg.angular.z), time.monotonic()
            return
        self._step(msg.linear.x, msg.angular.z)

    def _tick(self) -> None:
        fresh = time.monotonic() - self.commanded < COMMAND_TIMEOUT
        self._step(*(self.command if fresh else (0.0, 0.0)))

    def _step(self, linear: float, angular: float) -> None:
        self.sim.drive(*robot.wheel_speeds(linear, angular))
        self.steps += 1
        self._publish(*robot.body_twist(*self.sim.wheel_rates()))

    def _publish(self, linear: float, angular: float) -> None:
        x, y, _ = self.sim.pose()
        msg = self._odom_type()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(self.steps * self.period_ns, 1_000_000_000)
        msg.header.frame_id, msg.child_frame_id = f"{self.ns}/odom", f"{self.ns}/base_link"
        msg.pose.pose.position.x, msg.pose.pose.position.y = x, y
        o = msg.pose.pose.orientation  # pybullet's own quaternion: the environment reads the same yaw from it
        o.x, o.y, o.z, o.w = self.sim.orientation()
        msg.twist.twist.linear.x, msg.twist.twist.angular.z = linear, angular
        self._odom.publish(msg)

    def spin(self, stop: threading.Event) -> None:
        import rclpy

        try:
            while not stop.is_set():
                rclpy.spin_once(self.node, timeout_sec=0.1)
        finally:
            self.sim.close()
            self.node.destroy_node()
            rclpy.try_shutdown()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m services.ros2.standin", description=__doc__.splitlines()[0])
    p.add_argument("--robot", default="tb0", help="its ROS 2 namespace (default: tb0)")
    p.add_argument("--physics-hz", type=int, default=EnvConfig().physics_hz)
    p.add_argument("--control-hz", type=int, default=EnvConfig().control_hz)
    p.add_argument("--hand-placed", action="store_true", help="stand in for a real robot: no reset service, real time")
    args = p.parse_args(argv)
    try:
        namespace = namespaces((args.robot,))[args.robot]
    except RosNameError as exc:
        p.error(str(exc))
    load_rclpy()
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    config = EnvConfig(physics_hz=args.physics_hz, control_hz=args.control_hz)
    standin = StandIn(namespace, config, hand_placed=args.hand_placed)
    print(f"stand-in robot /{namespace}/sim up", flush=True)
    standin.spin(stop)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
