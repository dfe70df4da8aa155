"""The environment core: episodes of the rescue task on the pybullet TurtleBot 2 (no network, no clock).

An episode: `reset` draws a target in the arena and a start pose 1.5-3 m from it (from the generator
passed in) and rebuilds the world; each `step` (continuous: one control period of (v_l, v_ω)) or
`step_discrete` (Forward/Left/Right held for `discrete_hold` control periods) returns a StepOutcome.

- continuous mode: PG reward (+100 on success, else -0.5|v_l|; `reward="progress"` adds potential-based
  shaping toward the target, `reward="exit"` charges leaving the arena), limit `max_steps` control steps;
- discrete mode: Q reward (+100 on success, else -1), limit `max_discrete_steps` decisions;
- terminated when the mode's success test holds; truncated at the limit or on leaving the arena.

A task's factors (docs/family.md) act here: the robot's (wheel gains, latency: `factors.Actuators`; payload:
`sim.py`), the mission's (a time limit caps a continuous episode's steps) and the sensors' (the reading the
observation carries: `factors.Sensors`). Rewards and success are always the truth's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from schemas.errors import SarlError
from schemas.messages import Observation, Point2D, Pose2D, StepResult, TaskSpec
from services.environment import geometry, robot
from services.environment.config import EnvConfig
from services.environment.factors import Actuators, Sensors
from services.environment.sim import TurtleBotSim
from services.world_control.tasks import is_free

Mode = Literal["continuous", "discrete"]
_MAX_PLACEMENT_TRIES = 10_000


@dataclass(frozen=True)
class StepOutcome:
    """What one reset or step produced. Angles in degrees, distances in m."""

    x: float
    y: float
    yaw: float  # rad
    target: tuple[float, float]
    geometry: geometry.RelativeGeometry
    bins: tuple[int, int, int, int]  # ([d], [ω]/12, [β]/12, [ζ]/12)
    reward: float
    terminated: bool
    truncated: bool
    success: bool
    truncation_reason: str
    applied: tuple[float, float]  # (v_l, v_ω) after clipping
    step: int
    sim_time: float
    distance_driven: float
    reading: tuple[float, float]  # (d m, ω deg) as the sensors read them (the truth is `geometry`)
    visible: bool = True
    odometry: tuple[float, float] = (0.0, 0.0)  # (v m/s, ω rad/s) by wheel odometry

    @property
    def state(self) -> np.ndarray:
        """Continuous PG state (d m, ω deg) as read, float64."""
        return np.array(self.reading)

    def observation(self) -> Observation:
        g = self.geometry
        return Observation(
            d=self.reading[0],
            omega_deg=self.reading[1],
            beta_deg=g.beta_deg,
            zeta_deg=g.zeta_deg,
            d_bin=self.bins[0],
            omega_bin=self.bins[1],
            beta_bin=self.bins[2],
            zeta_bin=self.bins[3],
            pose=Pose2D(x=self.x, y=self.y, yaw=self.yaw),
            target=Point2D(x=self.target[0], y=self.target[1]),
            target_visible=self.visible,
            odom_linear=self.odometry[0],
            odom_angular=self.odometry[1],
            previous_linear=self.applied[0],
            previous_angular=self.applied[1],
        )

    def as_message(self, robot_id: str, episode: int, task_index: int | None) -> StepResult:
        return StepResult(
            robot=robot_id,
            episode=episode,
            step=self.step,
            observation=self.observation(),
            reward=self.reward,
            terminated=self.terminated,
            truncated=self.truncated,
            success=self.success,
            truncation_reason=self.truncation_reason,  # type: ignore[arg-type]
            applied_linear=self.applied[0],
            applied_angular=self.applied[1],
            sim_time=self.sim_time,
            distance_driven=self.distance_driven,
            task_index=task_index,
        )


class RobotHolds(SarlError, RuntimeError):
    """Raised by a `sim` whose robot waits for its operator (placed by hand, services/ros2/robot_link.py): the
    reset is refused as held, as while teleop holds the robot, not failed."""


class RescueEnvCore:
    """Episodes of "drive to the located target" under one task at a time. See the module docstring."""

    def __init__(self, config: EnvConfig | None = None, task: TaskSpec | None = None, sim=None):
        """`sim`: what the robot is (build, drive, pose, wheel_rates, close): pybullet's TurtleBotSim unless
        given; a robot that `takes_twist` is driven by body velocity (`drive_twist`) and reports its own
        (`body_twist`) instead, as a ROS 2 robot does (services/ros2/robot_link.py)."""
        self.config = config or EnvConfig()
        c = self.config
        self.sim = sim if sim is not None else TurtleBotSim(c)
        self.task = self.set_task(task or TaskSpec(index=1, name="paper-1 (100,50)", mu1=100.0, mu2=50.0))
        self._mode: Mode = "continuous"
        self._max_steps = c.max_steps
        self._last: StepOutcome | None = None

    def close(self) -> None:
        self.sim.close()

    # -------------------------------------------------------------------------------- episodes

    def set_task(self, task: TaskSpec) -> TaskSpec:
        """Use `task` from the next reset on (the world is rebuilt per episode). ValueError, naming the
        field, for a task this configuration cannot run."""
        c = self.config
        if task.patches and c.friction_mode != "robot":
            raise ValueError("patches: terrain patches need friction_mode='robot' (wheel-frame friction)")
        room = 2.0 * (task.arena_half_extent - c.target_margin)  # the square a start and target must fit in
        if room < c.start_distance[0]:
            raise ValueError(
                f"arena_half_extent: {task.arena_half_extent} m leaves a {room:.2f} m square inside the "
                f"{c.target_margin} m margin, too small for a start {c.start_distance[0]} m from the target"
            )
        self.task = task
        return task

    def reset(
        self,
        rng: np.random.Generator,
        mode: Mode = "continuous",
        start: tuple[float, float, float] | None = None,
        target: tuple[float, float] | None = None,
        max_steps: int | None = None,
    ) -> StepOutcome:
        """Start an episode. Start and target are drawn from `rng` unless given (x, y[, yaw])."""
        if mode not in ("continuous", "discrete"):
            raise ValueError(f"mode must be 'continuous' or 'discrete', got {mode!r}")
        if max_steps is not None and max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {max_steps}")
        target = self._draw_target(rng) if target is None else self._checked_point(target, "target")
        start = self._draw_start(rng, target) if start is None else self._checked_start(start)
        self.sim.build(self.task, start, target)
        self._mode = mode
        default_limit = self.config.max_steps if mode == "continuous" else self.config.max_discrete_steps
        self._max_steps = max_steps or default_limit
        if mode == "continuous" and self.task.time_limit is not None:  # the mission's limit: no more time
            self._max_steps = min(self._max_steps, self.task.time_limit)
        self._actuators = Actuators(self.task)
        self._sensors = Sensors(self.task, rng.spawn(1)[0] if Sensors.needs_draws(self.task) else None)
        self._target, self._steps, self._ticks, self._driven = target, 0, 0, 0.0
        self._last = self._outcome((0.0, 0.0), after_action=False)
        return self._last

    def step(self, linear: float, angular: float) -> StepOutcome:
        """Continuous mode: apply (v_l m/s, v_ω rad/s), clipped to ±1.5, for one control period."""
        self._require_running("continuous")
        applied = robot.clip_command(float(linear), float(angular))
        self._drive(applied)
        self._steps += 1
        return self._finish(applied)

    def step_discrete(self, action: int) -> StepOutcome:
        """Discrete mode: Forward (0), Left (1) or Right (2), held for `discrete_hold` control periods.

        The hold stops early once the success test holds, so passing through the goal counts.
        """
        self._require_running("discrete")
        if isinstance(action, bool) or not isinstance(action, int | np.integer) or not 0 <= int(action) <= 2:
            raise ValueError(f"discrete action must be 0 (F), 1 (L) or 2 (R), got {action!r}")
        command = self.config.discrete_actions[int(action)]
        applied = (command.linear, command.angular)
        for _ in range(self.config.discrete_hold):
            self._drive(applied)
            if self._success(*self._geometry()) or self._left_arena():
                break
        self._steps += 1
        return self._finish(applied)

    @property
    def last(self) -> StepOutcome | None:
        return self._last

    @property
    def mode(self) -> Mode:
        return self._mode

    # -------------------------------------------------------------------------------- internals

    def _require_running(self, mode: Mode) -> None:
        if self._last is None:
            raise RuntimeError("step called before reset(): call reset() first")
        if self._last.terminated or self._last.truncated:
            raise RuntimeError("the episode has ended (terminated or truncated): call reset()")
        if self._mode != mode:
            raise RuntimeError(f"episode was reset in {self._mode} mode; use the matching step method")

    def _drive(self, applied: tuple[float, float]) -> None:
        x0, y0, _ = self.sim.pose()
        acting = self._actuators.acting(applied)
        rates = self._actuators.wheel_rates(*robot.wheel_speeds(*acting))
        if getattr(self.sim, "takes_twist", False):  # a robot driven by its body velocity (a ROS 2 cmd_vel)
            self.sim.drive_twist(*(acting if self._actuators.unit_gains else robot.body_twist(*rates)))
        else:
            self.sim.drive(*rates)
        x1, y1, _ = self.sim.pose()
        self._driven += math.hypot(x1 - x0, y1 - y0)
        self._ticks += 1

    def _geometry(self) -> tuple[float, float]:
        x, y, yaw = self.sim.pose()
        g = geometry.relative_geometry(x, y, yaw, *self._target)
        return g.d, g.omega_deg

    def _success(self, d: float, omega_deg: float) -> bool:
        c = self.config
        if self._mode == "continuous":
            there = geometry.pg_success(d, omega_deg, c.reward_reading, c.pg_success_distance, c.pg_success_angle)
            return there and self._settled()
        return geometry.q_success(d, omega_deg, c.reward_reading)

    def _settled(self) -> bool:
        """The task's arrival test (TaskSpec.arrival_turn_rate): the body turning slower than its bound, read
        from the wheel rates, so that a robot spinning in place as it faces the target has not arrived."""
        bound = self.task.arrival_turn_rate
        return bound is None or abs(self._body_twist()[1]) < bound

    def _body_twist(self) -> tuple[float, float]:
        """(v m/s, ω rad/s) as the wheel encoders read it; a robot that reports its body velocity (a ROS 2
        robot's odometry) is taken at its word."""
        report = getattr(self.sim, "body_twist", None)
        return report() if report is not None else robot.body_twist(*self.sim.wheel_rates())

    def _left_arena(self) -> bool:
        x, y, _ = self.sim.pose()
        return max(abs(x), abs(y)) > self.task.arena_half_extent

    def _finish(self, applied: tuple[float, float]) -> StepOutcome:
        self._last = self._outcome(applied, after_action=True)
        return self._last

    def _outcome(self, applied: tuple[float, float], after_action: bool) -> StepOutcome:
        x, y, yaw = self.sim.pose()
        g = geometry.relative_geometry(x, y, yaw, *self._target)
        success = self._success(g.d, g.omega_deg)
        d, omega, visible = (self._sensors.read if after_action else self._sensors.start)(g.d, g.omega_deg)
        read = g if (d, omega) == (g.d, g.omega_deg) else geometry.RelativeGeometry(d, omega, g.beta_deg, g.zeta_deg)
        odometry = self._body_twist() if after_action else (0.0, 0.0)
        reward, reason = 0.0, ""
        if after_action:
            if self._mode == "continuous":
                reward = geometry.pg_reward(success, applied[0])
                if self.config.reward == "progress" and self._last is not None:
                    before = self._last.geometry
                    reward += geometry.progress_shaping((before.d, before.omega_deg), (g.d, g.omega_deg))
            else:
                reward = geometry.q_reward(success)
            if not success and self._left_arena():
                reason = "left_arena"
                if self._mode == "continuous" and self.config.reward == "exit":
                    reward += geometry.exit_charge(applied[0], self._max_steps - self._steps)
            elif not success and self._steps >= self._max_steps:
                reason = "step_limit"
        return StepOutcome(
            x=x,
            y=y,
            yaw=yaw,
            target=self._target,
            geometry=g,
            bins=read.bins(self.config.distance_bins),
            reward=reward,
            terminated=success and after_action,
            truncated=bool(reason),
            success=success,
            truncation_reason=reason,
            applied=applied,
            step=self._steps,
            sim_time=self._ticks / self.config.control_hz,
            distance_driven=self._driven,
            reading=(d, omega),
            visible=visible,
            odometry=odometry,
        )

    # ------------------------------------------------------------------------------ placement

    def _inside(self, x: float, y: float) -> bool:
        lim = self.task.arena_half_extent - self.config.target_margin
        return abs(x) <= lim and abs(y) <= lim

    def _draw_target(self, rng: np.random.Generator) -> tuple[float, float]:
        lim = self.task.arena_half_extent - self.config.target_margin
        for _ in range(_MAX_PLACEMENT_TRIES):
            x, y = (float(v) for v in rng.uniform(-lim, lim, size=2))
            if is_free(x, y, self.task.obstacles):
                return x, y
        raise RuntimeError("could not place the target: the arena is full of obstacles")

    def _draw_start(self, rng: np.random.Generator, target: tuple[float, float]) -> tuple[float, float, float]:
        lo, hi = self.config.start_distance
        for _ in range(_MAX_PLACEMENT_TRIES):
            r, bearing, yaw = rng.uniform(lo, hi), rng.uniform(-math.pi, math.pi), rng.uniform(-math.pi, math.pi)
            x, y = target[0] + r * math.cos(bearing), target[1] + r * math.sin(bearing)
            if self._inside(x, y) and is_free(x, y, self.task.obstacles):
                return float(x), float(y), float(yaw)
        raise RuntimeError(f"could not place the start {lo}-{hi} m from the target {target} inside the arena")

    def _checked_point(self, p: tuple[float, float], what: str) -> tuple[float, float]:
        x, y = (float(v) for v in p)
        if not (math.isfinite(x) and math.isfinite(y)) or max(abs(x), abs(y)) > self.task.arena_half_extent:
            raise ValueError(f"{what} {p} is outside the arena |x|,|y| <= {self.task.arena_half_extent} m")
        return x, y

    def _checked_start(self, start: tuple[float, ...]) -> tuple[float, float, float]:
        x, y = self._checked_point(start[:2], "start")  # type: ignore[arg-type]
        yaw = float(start[2]) if len(start) > 2 else 0.0
        if not math.isfinite(yaw):
            raise ValueError(f"start yaw must be finite, got {yaw}")
        return x, y, yaw
