"""The ROS 2 bridge of one robot (docs/ros2.md): its StepResults out as ROS 2 topics, `/R/cmd_vel` in as
sarl's teleop command. This shell decodes, calls `frames.py`, and hands over; it needs rclpy.

sarl's loop is never held up by ROS 2: zenoh's callbacks only put what they decoded into a bounded queue
(a full one drops and counts), and one thread publishes from it. The publishers keep the last 10 messages
of each topic, reliable and volatile, which default-QoS subscribers and best-effort ones
(`qos_profile_sensor_data`) both accept; the markers are transient-local (a viewer that joins later still
gets the arena). The cmd_vel subscription is best effort, which publishers of either kind reach. A cmd_vel
with a value that is not finite is dropped and counted; the others go to the environment's velocity mux
as teleop's do, whose priority over the agent and dead-man (0.5 s) then apply.
"""

from __future__ import annotations

import queue
import threading

import zenoh

from schemas import keys
from schemas.codec import encode
from schemas.messages import StepResult, TaskSpec
from services.ros2.frames import BridgeFrames, command
from services.ros2.messages import message_class, spin, to_ros
from services.runtime import ServiceRuntime

SERVICE = "ros2_bridge"
#: StepResults and TaskSpecs waiting for the ROS 2 side; past it they are dropped and counted.
QUEUE_LENGTH = 4096
DEPTH = 10


class Bridge:
    def __init__(self, rt: ServiceRuntime, robot: str, frames: BridgeFrames, node_name: str | None = None):
        import rclpy
        from rclpy.node import Node
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

        self.rt, self.robot, self.frames = rt, robot, frames
        self.queue: queue.Queue = queue.Queue(QUEUE_LENGTH)
        self.published = self.commands = 0
        self.context = rclpy.Context()
        rclpy.init(context=self.context, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        ns = frames.namespace
        self.node = Node(node_name or f"sarl_bridge_{ns}", context=self.context)
        reliable = QoSProfile(depth=DEPTH, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)  # fmt: skip
        topics = {f"/{ns}/odom": "nav_msgs/msg/Odometry", f"/{ns}/pose": "geometry_msgs/msg/PoseStamped",
                  f"/{ns}/markers": "visualization_msgs/msg/MarkerArray", f"/{ns}/reward": "std_msgs/msg/Float64",
                  f"/{ns}/events": "std_msgs/msg/String"}  # fmt: skip
        if frames.clock:
            topics["/clock"] = "rosgraph_msgs/msg/Clock"
        self.publishers = {
            topic: self.node.create_publisher(message_class(kind), topic, latched if "markers" in topic else reliable)
            for topic, kind in topics.items()
        }
        best_effort = QoSProfile(depth=DEPTH, reliability=ReliabilityPolicy.BEST_EFFORT)
        twist = message_class("geometry_msgs/msg/Twist")
        self.node.create_subscription(twist, f"/{ns}/cmd_vel", self._on_cmd_vel, best_effort)
        self._cmd_pub = rt.publisher(keys.env_cmd_vel(robot), express=True, priority=zenoh.Priority.INTERACTIVE_HIGH)
        rt.subscribe(keys.env_state(robot), lambda s: self._enqueue(s, StepResult, "env/state"))
        rt.subscribe(keys.env_world(robot), lambda s: self._enqueue(s, TaskSpec, "env/world"))
        rt.figures = lambda: {"published": self.published, "commands": self.commands,
                              "waiting": self.queue.qsize()}  # fmt: skip

    # ------------------------------------------------------------------------------ sarl -> ROS 2

    def _enqueue(self, sample, model: type, where: str) -> None:
        message = self.rt.decode_or_drop(model, sample.payload.to_bytes(), where)
        if message is None:
            return
        try:
            self.queue.put_nowait(message)
        except queue.Full:
            self.rt.count_drop(f"{where}: ROS 2 side behind", f"{QUEUE_LENGTH} messages already wait")

    def _publish(self, message) -> None:
        if isinstance(message, TaskSpec):
            self.frames.on_world(message)
            return
        for m in self.frames.on_step(message):
            self.publishers[m.topic].publish(to_ros(m.datatype, m.message))
            self.published += 1

    # ------------------------------------------------------------------------------ ROS 2 -> sarl

    def _on_cmd_vel(self, msg) -> None:
        with self.rt.guard("ros2 cmd_vel"):
            try:
                twist = command(
                    (msg.linear.x, msg.linear.y, msg.linear.z), (msg.angular.x, msg.angular.y, msg.angular.z)
                )
            except ValueError as exc:
                self.rt.count_drop("ros2 cmd_vel", exc)
                return
            self._cmd_pub.put(encode(twist))
            self.commands += 1

    # ---------------------------------------------------------------------------------- running

    def run(self) -> None:
        """Until the runtime stops: ROS 2's executor in a thread of its own, the publishing here."""
        from rclpy.executors import SingleThreadedExecutor

        executor = SingleThreadedExecutor(context=self.context)
        executor.add_node(self.node)
        spinner = threading.Thread(target=spin, args=(executor,), name="ros2-executor", daemon=True)
        spinner.start()
        self.rt.announce()
        try:
            while not self.rt.stopping:
                try:
                    message = self.queue.get(timeout=0.2)
                except queue.Empty:
                    continue
                with self.rt.guard("ros2 publish"):
                    self._publish(message)
        finally:  # the executor's thread stopped before the process ends (one left running aborts it)
            self.context.try_shutdown()
            executor.shutdown(timeout_sec=1.0)
            spinner.join(timeout=2.0)
            self.node.destroy_node()
