"""What a task's robot and sensor factors do, without pybullet (docs/family.md). Each is off at the TaskSpec's
default, and then changes nothing, down to the last bit: no random draw is made, no command is delayed.

- `Actuators`: a command takes effect `latency_steps` control steps after it is sent (the ones before it
  at first: zero), and each wheel achieves its commanded rate times its gain (a worn or damaged wheel).
- `Sensors`: the bearing reads ω plus `bearing_offset`; Gaussian noise of std `noise_d` (m) and
  `noise_omega` (rad) is added to d and ω; the target is out of sight beyond `visible_range`, and for
  `dropout_steps` steps from a step where a dropout starts (chance `dropout_rate`). Out of sight, d and ω
  hold their last reading. The start's reading is always in sight: the target has been located. The draws
  come from the episode's own generator, so an episode stays a function of its seed.
"""

from __future__ import annotations

import collections
import math

import numpy as np

from schemas.messages import TaskSpec
from services.environment.geometry import wrap180


class Actuators:
    def __init__(self, task: TaskSpec):
        self.gains = (task.wheel_gain_left, task.wheel_gain_right)
        self._queue: collections.deque[tuple[float, float]] = collections.deque(
            [(0.0, 0.0)] * task.latency_steps, maxlen=task.latency_steps + 1
        )

    def acting(self, command: tuple[float, float]) -> tuple[float, float]:
        """The (v_l, v_ω) that drives the robot this control step, given the one just sent."""
        if self._queue.maxlen == 1:
            return command
        self._queue.append(command)
        return self._queue.popleft()

    @property
    def unit_gains(self) -> bool:
        """Both wheels achieve what they are commanded (no worn wheel)."""
        return self.gains == (1.0, 1.0)

    def wheel_rates(self, left: float, right: float) -> tuple[float, float]:
        """The wheel rates (rad/s) the motors achieve for commanded ones."""
        gain_left, gain_right = self.gains
        return (left if gain_left == 1.0 else left * gain_left, right if gain_right == 1.0 else right * gain_right)


class Sensors:
    def __init__(self, task: TaskSpec, rng: np.random.Generator | None):
        """`rng`: the episode's generator for the sensor noise and dropouts (None when the task has none)."""
        self.task, self.rng = task, rng
        self._held = (0.0, 0.0)
        self._dropout_left = 0

    @staticmethod
    def needs_draws(task: TaskSpec) -> bool:
        return task.noise_d > 0 or task.noise_omega > 0 or (task.dropout_rate > 0 and task.dropout_steps > 0)

    def start(self, d: float, omega_deg: float) -> tuple[float, float, bool]:
        """The reading at an episode's start (always in sight)."""
        self._dropout_left = 0
        self._held = self._read(d, omega_deg)
        return (*self._held, True)

    def read(self, d: float, omega_deg: float) -> tuple[float, float, bool]:
        """(d m, ω deg, in sight) as read after a control step, for the true (d, ω)."""
        t = self.task
        in_range = t.visible_range is None or d <= t.visible_range
        if self._dropout_left > 0:
            self._dropout_left -= 1
            in_range = False
        elif t.dropout_rate > 0 and t.dropout_steps > 0 and self._draw() < t.dropout_rate:
            self._dropout_left = t.dropout_steps - 1
            in_range = False
        if not in_range:
            return (*self._held, False)
        self._held = self._read(d, omega_deg)
        return (*self._held, True)

    def _read(self, d: float, omega_deg: float) -> tuple[float, float]:
        t = self.task
        omega = math.radians(omega_deg) + t.bearing_offset
        if t.noise_d > 0:
            d = max(0.0, d + float(self.rng.normal(0.0, t.noise_d)))  # type: ignore[union-attr]
        if t.noise_omega > 0:
            omega += float(self.rng.normal(0.0, t.noise_omega))  # type: ignore[union-attr]
        if omega == math.radians(omega_deg):  # no offset, no noise: exactly the truth
            return d, omega_deg
        return d, wrap180(math.degrees(omega))

    def _draw(self) -> float:
        return float(self.rng.random())  # type: ignore[union-attr]
