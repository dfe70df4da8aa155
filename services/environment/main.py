"""`sarl environment` / `python -m services.environment`: the environment's options and start-up."""

from __future__ import annotations

from dataclasses import dataclass

from schemas.keys import DEFAULT_ROBOT
from services.environment.config import REWARD_OPTIONS, EnvConfig
from services.inbox import PACES, RECEIVE_MODES, Inbox, Wait
from services.options import ConfigError, connect_option, endpoints, option, parse_options
from services.runtime import ServiceRuntime, setup_logging
from services.session import LINKS, SessionConfig, peer_socket, with_peer_link

SERVICE = "environment"

_DEFAULTS = EnvConfig()


@dataclass(frozen=True)
class EnvironmentOptions:
    robot: str = option(DEFAULT_ROBOT, "the robot's id (its keys are sarl/<robot>/...)")
    mode: str = option("lockstep", "lockstep: step per Action (training); realtime: a control clock (teleop)",
                       choices=("lockstep", "realtime"))  # fmt: skip
    connect: str | None = connect_option()
    physics_hz: int = option(_DEFAULTS.physics_hz, "physics steps per second")
    control_hz: int = option(_DEFAULTS.control_hz, "control steps per second (physics_hz a multiple of it)")
    reward: str = option(_DEFAULTS.reward, "continuous-mode reward option (docs/learning.md, 'Reward options')",
                         choices=REWARD_OPTIONS)  # fmt: skip
    receive: str = option("channel", "how messages are taken in (docs/transport.md)", choices=RECEIVE_MODES)
    pace: str = option("hot", "lockstep: how to wait (docs/transport.md)", choices=tuple(PACES))
    spin: float | None = option(None, "lockstep: s to spin for the next action (overrides --pace)")
    link: str = option("router", "peer: a direct link for a co-located agent", choices=LINKS)
    backend: str = option("pybullet", "the robot: sarl's pybullet TurtleBot, or a ROS 2 robot through its own "
                          "cmd_vel and odom (the ros2 extra; docs/ros2.md)", choices=("pybullet", "ros2"))  # fmt: skip
    ros2_namespace: str | None = option(None, "--backend ros2: the robot's ROS 2 namespace (default: the robot id)")
    ros2_pace: str = option("lockstep", "--backend ros2: lockstep (a simulator that steps once per Twist) or "
                            "realtime (a real robot: each command held one control period)",
                            choices=("lockstep", "realtime"))  # fmt: skip

    def config(self) -> EnvConfig:
        return EnvConfig(physics_hz=self.physics_hz, control_hz=self.control_hz, reward=self.reward)  # type: ignore[arg-type]

    def __post_init__(self) -> None:
        self.config()  # a bad rate or reward fails here, named
        if self.backend == "ros2":
            self.ros2_link()

    def ros2_link(self) -> tuple[str, str]:
        """(namespace, pace) of the ROS 2 robot; ConfigError naming a bad namespace or a missing extra."""
        from services.ros2.main import MISSING, ros2_available
        from services.ros2.names import RosNameError, namespaces

        if not ros2_available():
            raise ConfigError(f"--backend ros2: {MISSING}")
        try:
            mapping = {self.robot: self.ros2_namespace} if self.ros2_namespace else {}
            return namespaces((self.robot,), mapping)[self.robot], self.ros2_pace
        except RosNameError as exc:
            raise ConfigError(f"--backend ros2: {exc}") from None


def run(opts: EnvironmentOptions) -> int:
    # pybullet is loaded here, not when a command line that lists these options is built
    from services.environment.core import RescueEnvCore
    from services.environment.lockstep import LockstepEnv
    from services.environment.service import EnvironmentService
    from services.world_control.tasks import paper_task

    setup_logging()
    config = opts.config()
    session = SessionConfig.from_env(connect=endpoints(opts.connect))
    if opts.link == "peer":
        session = with_peer_link(session, peer_socket(opts.robot, session.connect[0]), serve=True)
    realtime = opts.mode == "realtime"
    core = RescueEnvCore(config, paper_task(1), sim=_ros2_robot(opts) if opts.backend == "ros2" else None)
    try:
        with ServiceRuntime(SERVICE, opts.robot, session) as rt:
            wait = PACES[opts.pace][SERVICE]
            if realtime or opts.spin is not None:
                wait = Wait(spin=0.0 if realtime else opts.spin, lead=wait.lead)
            service = EnvironmentService(
                rt, opts.robot, LockstepEnv(core, opts.robot), Inbox(rt, opts.receive, wait), realtime
            )
            service.run(1.0 / config.control_hz)
    finally:
        core.close()
    return 0


def _ros2_robot(opts: EnvironmentOptions):
    """The ROS 2 robot the core drives in pybullet's place. A robot not there is a ConnectionError (restarted),
    a topic of another type a ConfigError (not)."""
    from services.ros2.main import load_rclpy
    from services.ros2.robot_link import Ros2Robot, TopicTypeMismatch

    load_rclpy()
    namespace, pace = opts.ros2_link()
    try:  # (RobotMissing, a ConnectionError: one line and exit 1, which the supervisor restarts)
        return Ros2Robot(namespace, opts.control_hz, pace)
    except TopicTypeMismatch as exc:
        raise ConfigError(str(exc)) from None


def main(argv: list[str] | None = None) -> int:
    return run(parse_options(EnvironmentOptions, argv, "sarl environment", __doc__.splitlines()[0]))
