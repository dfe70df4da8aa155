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
    """One line of at most `width` characters: what is being sent, who drives, the robot's (d, ω) as read
    (and whether the target is in sight), the task, the speed scales, the pose and the odometry, as the
    environment last reported them. When they do not all fit,
    the least needed go first (pose, scales, task), so the line never wraps and redraws in place."""
    twist = state.twist()
    parts = [  # (drop order: higher goes first, text), in display order
        (4, f"scale {state.speed:.2f} m/s {state.turn:.2f} rad/s"),
        (0, f"sending {twist.linear.x:+.2f} m/s {twist.angular.z:+.2f} rad/s"),
    ]
    if latest is None:
        parts.append((1, "no state from the environment yet"))
    else:
        o = latest.observation
        task = "-" if latest.task_index is None else str(latest.task_index)
        parts += [
            (1, f"{latest.controlled_by} drives"),
            (3, f"task {task} ep {latest.episode} step {latest.step}"),
            (2, f"d {o.d:.2f} m ω {o.omega_deg:+.0f}°" + ("" if o.target_visible else " (target out of sight)")),
            (5, f"pose ({o.pose.x:+.2f}, {o.pose.y:+.2f}, {math.degrees(o.pose.yaw):+.0f}°)"),
            (6, f"odom {o.odom_linear:+.2f} m/s {o.odom_angular:+.2f} rad/s"),
        ]
    while len(parts) > 1 and len(" | ".join(text for _, text in parts)) > width:
        parts.remove(max(parts, key=lambda part: part[0]))
    return " | ".join(text for _, text in parts)[: max(width, 0)]
