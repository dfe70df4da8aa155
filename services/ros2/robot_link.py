"""A ROS 2 robot in the place of pybullet (`sarl environment --backend ros2`, docs/ros2.md, "Your robot as a
sarl environment"): the environment's core (services/environment/core.py) drives it in `TurtleBotSim`'s
place, through `build`, `drive_twist` (it `takes_twist`: body velocities, not wheel rates), `pose` and
`body_twist`, and keeps everything else (the task's geometry, rewards, success, sensor factors, latency
and wheel gains) as on the native backend.

The robot's own topics, under its namespace R: it takes `/R/cmd_vel` (geometry_msgs/Twist) and publishes
`/R/odom` (nav_msgs/Odometry, the pose in its odom frame). `drive_twist` sends the command for one control
period:

- ``lockstep`` (a simulator that steps once per Twist and answers with one Odometry, as the stand-in does,
  `standin.py`): the next Odometry after the command is the state after the period;
- ``realtime`` (a real robot): the command is held for one control period, then the newest Odometry is
  the state.

A reset: where the robot offers a simulator's interface, a node `/R/sim` with parameters `task` (the
TaskSpec as JSON), `start` ([x, y, yaw]) and `target` ([x, y]) and a std_srvs/Trigger `/R/sim/reset`,
the environment sets them and triggers it; the reply's message says which of the task's physical factors
the simulator applied (JSON {"applied": [...]}). Otherwise (a real robot, placed by hand) the reset waits
for the operator, who places the robot and calls `/R/sarl/placed` (std_srvs/Trigger): until then the agent's
reset is refused as held (`RobotHolds`, the environment's reply `teleop_holds`), as while teleop holds.

Bad input: an Odometry with a value that is not finite is dropped and counted, never used; a topic no robot
publishes fails the link in one line naming it within `discovery_timeout` s (`RobotMissing`); a topic of
another type is refused naming both types (`TopicTypeMismatch`).
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time

from schemas.errors import SarlError
from schemas.messages import TaskSpec
from services.environment import robot
from services.environment.core import RobotHolds
from services.ros2.messages import message_class, spin

log = logging.getLogger("sarl.environment")

#: The task's factors only the robot itself can take (physics); sarl applies the rest (latency, wheel gains,
#: the sensors') to what it sends and reads, on any robot.
PHYSICAL = ("friction", "patches", "obstacles", "payload")
ODOM, TWIST = "nav_msgs/msg/Odometry", "geometry_msgs/msg/Twist"


class RobotMissing(SarlError, ConnectionError):
    """A topic of the robot never appeared (one line naming it): exit 1, which the supervisor restarts, as
    for a router not there yet."""


class TopicTypeMismatch(SarlError, ValueError):
    """A topic of the robot carries another type than sarl's (one line naming both): no restart mends it."""


def physical_factors(task: TaskSpec) -> list[str]:
    """The physical factors `task` sets away from their defaults (what a robot would have to take)."""
    default = TaskSpec.model_fields
    out = []
    if (task.mu1, task.mu2) != (default["mu1"].default, default["mu2"].default):
        out.append("friction")
    if task.patches:
        out.append("patches")
    if task.obstacles:
        out.append("obstacles")
    if task.payload != default["payload"].default:
        out.append("payload")
    return out


class Ros2Robot:
    """The robot of namespace `namespace` as the core's `sim` (module docstring)."""

    def __init__(self, namespace: str, control_hz: int, pace: str = "lockstep", step_timeout: float = 10.0,
                 discovery_timeout: float = 10.0):  # fmt: skip
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        if pace not in ("lockstep", "realtime"):
            raise ValueError(f"pace must be lockstep or realtime, got {pace!r}")
        self.ns, self.period, self.pace, self.step_timeout = namespace, 1.0 / control_hz, pace, step_timeout
        self.context = rclpy.Context()
        rclpy.init(context=self.context, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self.node = Node(f"sarl_environment_{namespace}", context=self.context)
        self._cond = threading.Condition()
        self._odom: tuple[float, float, float, float, float] | None = None  # x, y, yaw, v, ω
        self.odometry = 0  # finite Odometry messages taken
        self.refused = 0  # Odometry messages with a value that is not finite
        self.placed = False
        self.applied: list[str] = []  # the physical factors the robot took at its last reset
        self.task: TaskSpec | None = None
        self._built = False
        self._said: int | None = None  # the task whose factors were last said
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self._cmd = self.node.create_publisher(message_class(TWIST), f"/{namespace}/cmd_vel", reliable)
        self.node.create_subscription(message_class(ODOM), f"/{namespace}/odom", self._on_odom, reliable)
        from std_srvs.srv import Trigger

        self._reset = self.node.create_client(Trigger, f"/{namespace}/sim/reset")
        self.node.create_service(Trigger, f"/{namespace}/sarl/placed", self._on_placed)
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self.node)
        self._spinner = threading.Thread(target=spin, args=(self._executor,), name="ros2-robot", daemon=True)
        self._spinner.start()
        try:
            self._discover(discovery_timeout)
        except BaseException:  # (no robot, or a topic of another type): a spinner left running aborts the process
            self.close()
            raise
        self.simulator = self._reset.wait_for_service(timeout_sec=1.0)
        if self.simulator:
            from rclpy.parameter_client import AsyncParameterClient

            self._params = AsyncParameterClient(self.node, f"/{namespace}/sim")

    # ------------------------------------------------------------------------------ discovery

    def _discover(self, timeout: float) -> None:
        """Both topics there with the right types within `timeout` s, else RobotMissing naming them."""
        deadline = time.monotonic() + timeout
        wanted = {f"/{self.ns}/odom": (ODOM, self.node.count_publishers),
                  f"/{self.ns}/cmd_vel": (TWIST, self.node.count_subscribers)}  # fmt: skip
        while True:
            types = dict(self.node.get_topic_names_and_types())
            for topic, (kind, _) in wanted.items():
                other = [t for t in types.get(topic, []) if t != kind]
                if other:
                    raise TopicTypeMismatch(
                        f"{topic} carries {', '.join(other)}, not {kind}: is this the robot's namespace?"
                    )
            missing = [t for t, (_, count) in wanted.items() if count(t) == 0]
            if not missing:
                return
            if time.monotonic() > deadline:
                what = {f"/{self.ns}/odom": "publishes", f"/{self.ns}/cmd_vel": "subscribes to"}
                raise RobotMissing("; ".join(f"no robot {what[t]} {t}" for t in missing) + f" (waited {timeout:g} s)")
            time.sleep(0.05)

    # ----------------------------------------------------------------------------- odometry in

    def _on_odom(self, msg) -> None:
        p, q, t = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist
        values = (p.x, p.y, q.x, q.y, q.z, q.w, t.linear.x, t.angular.z)
        if not all(math.isfinite(v) for v in values):
            self.refused += 1
            log.warning("dropped an Odometry on /%s/odom with a value that is not finite (%d so far)", self.ns,
                        self.refused)  # fmt: skip
            return
        yaw = robot.yaw_of(q.x, q.y, q.z, q.w)
        with self._cond:
            self._odom = (p.x, p.y, yaw, t.linear.x, t.angular.z)
            self.odometry += 1
            self._cond.notify_all()

    def _next_odometry(self, seen: int, what: str) -> None:
        with self._cond:
            if not self._cond.wait_for(lambda: self.odometry > seen, self.step_timeout):
                raise RuntimeError(f"no Odometry on /{self.ns}/odom within {self.step_timeout:g} s after {what}")

    def _on_placed(self, request, response):
        with self._cond:
            self.placed = True
        response.success, response.message = True, "placed: the next reset starts the episode here"
        log.info("the operator says the robot is placed")
        return response

    # --------------------------------------------------------------------------- the sim's face

    @property
    def built(self) -> bool:
        return self._built

    def build(self, task: TaskSpec, start: tuple[float, float, float], target: tuple[float, float]) -> None:
        """Start an episode at `start` (module docstring); RobotHolds while a robot placed by hand waits for
        its operator."""
        self.task = task
        if not self.simulator:
            with self._cond:
                placed, self.placed = self.placed, False
            if not placed:
                self._say_physics(task, [])
                raise RobotHolds(f"place the robot at x={start[0]:.2f} m, y={start[1]:.2f} m, yaw={start[2]:.2f} rad "
                                 f"(its odom frame), then: ros2 service call /{self.ns}/sarl/placed "
                                 "std_srvs/srv/Trigger")  # fmt: skip
            self.applied = []
            self._built = True
            return
        from rclpy.parameter import Parameter

        params = [Parameter("task", value=task.model_dump_json()), Parameter("start", value=[float(v) for v in start]),
                  Parameter("target", value=[float(v) for v in target])]  # fmt: skip
        self._wait(self._params.set_parameters_atomically(params), "setting /sim's parameters")
        seen = self.odometry
        reply = self._wait(self._reset.call_async(self._reset.srv_type.Request()), "/sim/reset")
        if not reply.success:
            raise RuntimeError(f"/{self.ns}/sim/reset failed: {reply.message}")
        self._next_odometry(seen, "a reset")
        try:
            self.applied = list(json.loads(reply.message).get("applied", []))
        except (ValueError, AttributeError):
            self.applied = []
        self._say_physics(task, self.applied)
        self._built = True

    def _say_physics(self, task: TaskSpec, applied: list[str]) -> None:
        """Which of the task's physical factors the robot does not take (said once a task)."""
        left_out = [f for f in physical_factors(task) if f not in applied]
        if left_out and self._said != task.index:
            log.info("task %d: the robot does not take %s; it runs with its own", task.index, ", ".join(left_out))
        self._said = task.index

    def _wait(self, future, what: str):
        done = threading.Event()
        future.add_done_callback(lambda _: done.set())
        if not done.wait(self.step_timeout):
            raise RuntimeError(f"{what} did not answer within {self.step_timeout:g} s")
        return future.result()

    #: the core sends this robot body velocities (`drive_twist`), not wheel rates
    takes_twist = True

    def drive_twist(self, linear: float, angular: float) -> None:
        """(v m/s, ω rad/s) as the robot's Twist for one control period (module docstring)."""
        msg = message_class(TWIST)()
        msg.linear.x, msg.angular.z = float(linear), float(angular)
        seen = self.odometry
        self._cmd.publish(msg)
        if self.pace == "lockstep":
            self._next_odometry(seen, "a command")
        else:
            time.sleep(self.period)

    def pose(self) -> tuple[float, float, float]:
        """(x, y, yaw) of the newest Odometry, m and rad."""
        return self._newest()[:3]

    def body_twist(self) -> tuple[float, float]:
        """(v m/s, ω rad/s) of the newest Odometry's twist."""
        return self._newest()[3:]

    def _newest(self) -> tuple[float, float, float, float, float]:
        if self._odom is None:
            raise RuntimeError(f"no Odometry on /{self.ns}/odom yet")
        return self._odom

    def figures(self) -> dict[str, int]:
        """For `sarl status`: the Odometry messages taken and those refused (not finite)."""
        return {"odometry": self.odometry, "odometry_refused": self.refused}

    def close(self) -> None:
        """Stop the executor's thread before the process ends (a thread of rclpy's left running aborts it)."""
        self.context.try_shutdown()
        self._executor.shutdown(timeout_sec=1.0)
        self._spinner.join(timeout=2.0)
        self.node.destroy_node()
