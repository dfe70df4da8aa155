"""Key -> Twist mapping of teleop_twist_keyboard, as a pure function.

    u    i    o        i forward, , back, j / l turn left / right, u o m . forward/back while turning
    j    k    l        k or space: stop
    m    ,    .        q/z: both speeds x1.1 / x0.9, w/x: linear only, e/c: angular only

A differential drive uses linear.x (m/s) and angular.z (rad/s). Defaults: 0.5 m/s, 1.0 rad/s.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from schemas.messages import Twist, Vector3

#: key -> (x, th): direction of linear.x and angular.z
MOVE_BINDINGS: dict[str, tuple[int, int]] = {
    "i": (1, 0),
    "o": (1, -1),
    "j": (0, 1),
    "l": (0, -1),
    "u": (1, 1),
    ",": (-1, 0),
    ".": (-1, 1),
    "m": (-1, -1),
}
#: key -> (linear factor, angular factor)
SPEED_BINDINGS: dict[str, tuple[float, float]] = {
    "q": (1.1, 1.1),
    "z": (0.9, 0.9),
    "w": (1.1, 1.0),
    "x": (0.9, 1.0),
    "e": (1.0, 1.1),
    "c": (1.0, 0.9),
}
STOP_KEYS = {"k", " "}
MAX_SPEED = 1.5  # the paper's clip, m/s and rad/s


@dataclass(frozen=True)
class TeleopState:
    speed: float = 0.5  # m/s
    turn: float = 1.0  # rad/s
    x: int = 0
    th: int = 0

    def twist(self) -> Twist:
        return Twist(linear=Vector3(x=self.x * self.speed), angular=Vector3(z=self.th * self.turn))


def apply_key(state: TeleopState, key: str) -> TeleopState:
    """The state after one key press. Unknown keys stop the robot, as in teleop_twist_keyboard."""
    if key in MOVE_BINDINGS:
        x, th = MOVE_BINDINGS[key]
        return replace(state, x=x, th=th)
    if key in SPEED_BINDINGS:
        fl, fa = SPEED_BINDINGS[key]
        return replace(state, speed=min(state.speed * fl, MAX_SPEED), turn=min(state.turn * fa, MAX_SPEED))
    return replace(state, x=0, th=0)


def nearest_discrete_action(linear: float, angular: float) -> int:
    """The Q-learning action (0 F, 1 L, 2 R) a twist stands for; -1 for a stop or a reverse."""
    if linear <= 0.0 and angular == 0.0:
        return -1
    if angular > 0.0:
        return 1
    if angular < 0.0:
        return 2
    return 0
