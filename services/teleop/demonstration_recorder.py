"""Record demonstrations from teleop: each Twist sent is paired with the latest StepResult seen."""

from __future__ import annotations

import numpy as np

from schemas.messages import Demonstration, StepResult, Twist
from services.teleop.keys import nearest_discrete_action


class DemonstrationRecorder:
    """Splits recordings at episode boundaries; a pair is kept only while the robot is moving or asked to."""

    def __init__(self, robot: str, task_index: int | None = None):
        self.robot, self.task_index = robot, task_index
        self.done: list[Demonstration] = []
        self._rows: list[tuple] = []
        self._episode: int | None = None
        self._success = False

    def add(self, state: StepResult | None, twist: Twist) -> None:
        if state is None:
            return
        if self._episode is not None and state.episode != self._episode:
            self._close()
        self._episode = state.episode
        self._success = self._success or state.success
        if twist.linear.x == 0.0 and twist.angular.z == 0.0:
            return  # idle ticks say nothing about the user's choice
        o = state.observation
        self._rows.append(
            (
                (o.d, o.omega_deg),
                (o.d_bin, o.omega_bin, o.beta_bin, o.zeta_bin),
                (twist.linear.x, twist.angular.z),
                nearest_discrete_action(twist.linear.x, twist.angular.z),
            )
        )
        if state.task_index is not None:
            self.task_index = state.task_index

    def _close(self) -> None:
        if self._rows:
            s, b, t, a = zip(*self._rows, strict=True)
            self.done.append(
                Demonstration(
                    robot=self.robot,
                    task_index=self.task_index,
                    states=np.array(s),
                    discrete_states=np.array(b, dtype=np.int64),
                    twists=np.array(t),
                    action_indices=np.array(a, dtype=np.int64),
                    success=self._success,
                )
            )
        self._rows, self._success = [], False

    def finish(self) -> list[Demonstration]:
        self._close()
        return self.done
