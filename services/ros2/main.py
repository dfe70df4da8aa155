"""`sarl ros2` / `python -m services.ros2`: the ROS 2 bridge of one robot (bridge.py; docs/ros2.md). Without
the `ros2` extra it says so in one line and exits 2."""

from __future__ import annotations

import importlib.util
import os
import sys
from dataclasses import dataclass
from pathlib import Path

from schemas.keys import DEFAULT_ROBOT
from services.environment.config import EnvConfig
from services.options import ConfigError, connect_option, endpoints, option, parse_options
from services.ros2.names import RosNameError, namespaces, parse_mapping
from services.runtime import ServiceRuntime, setup_logging
from services.session import SessionConfig

MISSING = "the ros2 extra (rclpy and the ROS 2 message packages) is not installed: pip install 'sarl[ros2]'"
#: Set in a process this module started again with the venv's lib/ on the loader's path.
REEXEC = "SARL_ROS2_LIBRARY_PATH"


@dataclass(frozen=True)
class Ros2Options:
    connect: str | None = connect_option()
    robot: str = option(DEFAULT_ROBOT, "the robot to bridge")
    namespace: str | None = option(None, "its ROS 2 namespace (default: the robot id, which must then be a ROS 2 name)")
    clock: bool = option(False, "publish /clock from this robot's simulation clock (one robot of a fleet does)")
    control_hz: int = option(EnvConfig().control_hz, "the environment's control rate (stamps, the clock's step)")

    def ros_namespace(self) -> str:
        mapping = parse_mapping((f"{self.robot}={self.namespace}",)) if self.namespace else {}
        try:
            return namespaces((self.robot,), mapping)[self.robot]
        except RosNameError as exc:
            raise ConfigError(str(exc)) from None

    def __post_init__(self) -> None:
        self.ros_namespace()


def ros2_available() -> bool:
    return importlib.util.find_spec("rclpy") is not None


def library_env(env: dict[str, str]) -> dict[str, str]:
    """`env` with the venv's lib/ first on LD_LIBRARY_PATH, where the ros2 extra is installed: what a process
    that loads rclpy may need at its start (docs/ros2.md, "Installing"). The supervisor gives it to every
    service it starts."""
    if not ros2_available():
        return env
    lib = str(Path(sys.prefix) / "lib")
    paths = [p for p in env.get("LD_LIBRARY_PATH", "").split(":") if p and p != lib]
    return {**env, "LD_LIBRARY_PATH": ":".join([lib, *paths])}


def load_rclpy() -> None:
    """Import rclpy; where its libraries are not found, run this process again with the venv's lib/ on
    LD_LIBRARY_PATH (the dynamic loader reads it only at a process's start)."""
    try:
        import rclpy  # noqa: F401
    except ImportError:
        if os.environ.get(REEXEC):
            raise
        os.execve(sys.executable, [sys.executable, *sys.orig_argv[1:]], {**library_env(dict(os.environ)), REEXEC: "1"})


def run(opts: Ros2Options) -> int:
    if not ros2_available():
        print(f"sarl ros2: {MISSING}", file=sys.stderr)
        return 2
    load_rclpy()
    from services.ros2.bridge import SERVICE, Bridge
    from services.ros2.frames import BridgeFrames

    setup_logging()
    frames = BridgeFrames(opts.ros_namespace(), opts.control_hz, clock=opts.clock)
    with ServiceRuntime(SERVICE, opts.robot, SessionConfig.from_env(connect=endpoints(opts.connect))) as rt:
        Bridge(rt, opts.robot, frames).run()
    return 0


def main(argv: list[str] | None = None) -> int:
    return run(parse_options(Ros2Options, argv, "sarl ros2", "mirror a robot into ROS 2 and take its cmd_vel back"))
