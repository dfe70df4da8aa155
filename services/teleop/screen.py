"""What the teleop terminal shows, as pure functions of the teleop state and the newest StepResult: the
banner, and one status line the client redraws in place at every tick."""

from __future__ import annotations

import math

from schemas.messages import StepResult
from services.teleop.keys import TeleopState


def banner(robot: str) -> str:
    return (
        f"sarl teleop: driving {robot}, keys as ROS teleop_twist_keyboard\n"
        "   u    i    o        q/z: speeds x1.1/x0.9   w/x: linear only   e/c: angular only\n"
        "   j    k    l        k or space: stop        Ctrl-C: quit\n"
        "   m    ,    .        the robot stops 0.5 s after the last key\n"
    )


def status_line(state: TeleopState, latest: StepResult | None, width: int = 160) -> str:
    """One line: scales, what is being sent, and the robot as the environment last reported it."""
    twist = state.twist()
    parts = [
        f"scale {state.speed:.2f} m/s {state.turn:.2f} rad/s",
        f"sending {twist.linear.x:+.2f} m/s {twist.angular.z:+.2f} rad/s",
    ]
    if latest is None:
        parts.append("no state from the environment yet")
    else:
        o = latest.observation
        task = "-" if latest.task_index is None else str(latest.task_index)
        parts += [
            f"{latest.controlled_by} drives",
            f"task {task} ep {latest.episode} step {latest.step}",
            f"d {o.d:.2f} m ω {o.omega_deg:+.0f}°",
            f"pose ({o.pose.x:+.2f}, {o.pose.y:+.2f}, {math.degrees(o.pose.yaw):+.0f}°)",
        ]
    return " | ".join(parts)[:width]
