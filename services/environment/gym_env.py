"""Gymnasium front-ends of the environment core: `TurtleBotRescue-v0`, `TurtleBotRescueDiscrete-v0` and
`TurtleBotRescueFamily-v0`.

## TurtleBotRescue-v0 (continuous, the paper's PG setting)

A simulated TurtleBot 2 (pybullet, 240 Hz physics, 10 Hz control) must drive to a target it has
located, on ground whose friction is given by a task (Gazebo (μ1, μ2); paper tasks 1-5).

- Observation: ``Box([0, -180], [d_max, 180], float32)``: (d in m, ω in degrees, CCW positive, from the
  heading to the target). d_max is the arena diagonal.
- Action: ``Box(-1.5, 1.5, (2,), float32)``: (v_l m/s, v_ω rad/s); out-of-range values are clipped as in
  the paper, NaN raises. The raw range is the default, for fidelity to the paper's θ.
- ``normalize=True``: both spaces become ``Box(-1, 1, (2,), float32)``: the observation is
  (2 d / d_max − 1, ω / 180°), the action is scaled by 1.5 onto (v_l, v_ω). What off-the-shelf deep RL
  (Stable-Baselines3 and the like) expects; `check_env` then has nothing to warn about.
- Reward (``config={"reward": ...}``, `EnvConfig.reward`): ``"paper"`` (default): +100 when d < 0.55 m and
  |ω| < 0.2 rad, else -0.5 |v_l|. ``"progress"``: the paper's plus Φ(s') − Φ(s) with
  Φ(s) = −(10 d + 5 |ω|) (d in m, ω in rad), potential-based shaping that keeps the optimal policies and
  gives a learner from scratch a gradient before its first success. ``"exit"``: the paper's, with leaving
  the arena charged the steps it cut short (docs/learning.md, "Reward options").
- Start: target uniform in the arena (0.5 m margin), robot 1.5-3 m from it with uniform bearing and
  heading, drawn from the env's own seeded generator.
- Episode end: terminated on success; truncated after 200 steps or on leaving the arena.

## TurtleBotRescueDiscrete-v0 (the paper's Q-learning setting)

- Observation: ``MultiDiscrete([n_d, 30])`` = ([d], [ω]/12), or with ``state="3d"``
  ``MultiDiscrete([n_d, 30, 30])`` = ([d], [β]/12, [ζ]/12).
- Action: ``Discrete(3)``: Forward, Left, Right (magnitudes and hold in EnvConfig).
- Reward: +100 when [d] < 1 and |[ω]/12| < 2, else -1. Truncated after 100 decisions.

## TurtleBotRescueFamily-v0 (the `rescue` task family, docs/family.md)

The continuous task on a task of the family: each reset draws one (task index uniform in
``[6, 6 + family_size)`` of a ``TaskCatalog(seed=catalog_seed, family="rescue")``) unless
``options={"task": ...}`` names one (an index or a TaskSpec). The robot's and the sensors' factors act.

- Observation: ``Box(7,)``, the `rich` feature map's inputs: (d m, ω deg) as read, the odometry
  (v m/s, ω rad/s), the previous command (v_l, v_ω) and whether the target is in sight (0 or 1).
- Action, reward and ends as TurtleBotRescue-v0; an episode also ends at the task's time limit.

All accept ``reset(options={"task": TaskSpec | 1-5 | (μ1, μ2), "start": (x, y, yaw), "target": (x, y)})``.
`info` carries the true d and ω, success, distance_driven, truncation_reason and the task index.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from schemas.messages import ACTION_LIMIT, ANGLE_BINS, TaskSpec
from services.environment.config import EnvConfig
from services.environment.core import RescueEnvCore, StepOutcome
from services.world_control.tasks import paper_task


def _as_task(task: Any, arena_half_extent: float | None = None) -> TaskSpec:
    if isinstance(task, TaskSpec):
        return task
    if isinstance(task, int) and not isinstance(task, bool):
        return paper_task(task) if arena_half_extent is None else paper_task(task, arena_half_extent)
    if isinstance(task, tuple | list) and len(task) == 2:
        kw = {} if arena_half_extent is None else {"arena_half_extent": arena_half_extent}
        return TaskSpec(name=f"({task[0]:g},{task[1]:g})", mu1=float(task[0]), mu2=float(task[1]), **kw)
    raise ValueError(f"task must be a TaskSpec, a paper task index 1-5 or a (mu1, mu2) pair, got {task!r}")


class _RescueBase(gym.Env):
    metadata: ClassVar[dict[str, Any]] = {"render_modes": [], "render_fps": 10}

    def __init__(self, task: Any = 1, config: EnvConfig | dict | None = None, render_mode: str | None = None):
        if render_mode is not None:
            raise ValueError(f"render_mode {render_mode!r} not supported (DIRECT mode only)")
        self.config = config if isinstance(config, EnvConfig) else EnvConfig(**(config or {}))
        self.core = RescueEnvCore(self.config, _as_task(task))
        self._arena = self.core.task.arena_half_extent

    def _reset_core(self, seed: int | None, options: dict | None, mode: str) -> StepOutcome:
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"task", "start", "target"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)} (task, start, target)")
        if "task" in options:
            task = _as_task(options["task"], self._arena if not isinstance(options["task"], TaskSpec) else None)
            if task.arena_half_extent > self._arena:
                raise ValueError(f"task arena {task.arena_half_extent} m exceeds the observation bound {self._arena} m")
            self.core.set_task(task)
        return self.core.reset(self.np_random, mode, options.get("start"), options.get("target"))  # type: ignore[arg-type]

    @staticmethod
    def _info(o: StepOutcome, task: TaskSpec) -> dict[str, Any]:
        return {
            "d": o.geometry.d,
            "omega_deg": o.geometry.omega_deg,
            "success": o.success,
            "distance_driven": o.distance_driven,
            "truncation_reason": o.truncation_reason,
            "task_index": task.index,
            "pose": (o.x, o.y, o.yaw),
        }

    def close(self) -> None:
        self.core.close()


class TurtleBotRescueEnv(_RescueBase):
    """TurtleBotRescue-v0: continuous (d, ω) -> (v_l, v_ω), the paper's PG reward (module docstring);
    `normalize=True` scales both to [-1, 1]."""

    def __init__(
        self,
        task: Any = 1,
        config: EnvConfig | dict | None = None,
        render_mode: str | None = None,
        normalize: bool = False,
    ):
        super().__init__(task, config, render_mode)
        self.normalize = bool(normalize)
        self.d_max = 2.0 * math.sqrt(2.0) * self._arena
        if self.normalize:
            self.observation_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
            self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        else:
            self.observation_space = spaces.Box(
                np.array([0.0, -180.0], np.float32), np.array([self.d_max, 180.0], np.float32), dtype=np.float32
            )
            self.action_space = spaces.Box(-ACTION_LIMIT, ACTION_LIMIT, shape=(2,), dtype=np.float32)

    def _obs(self, o: StepOutcome) -> np.ndarray:
        d, omega = o.reading  # what the sensors read: the truth unless a task's sensor factors say otherwise
        if self.normalize:  # d over [0, d_max] and ω over [-180, 180] onto [-1, 1]
            return np.clip(np.array((2.0 * d / self.d_max - 1.0, omega / 180.0), dtype=np.float32), -1.0, 1.0)
        return np.array((d, omega), dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        o = self._reset_core(seed, options, "continuous")
        return self._obs(o), self._info(o, self.core.task)

    def step(self, action):
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (2,):
            raise ValueError(f"action must have 2 components (v_l, v_omega), got shape {np.shape(action)}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, got {a.tolist()}")
        if self.normalize:  # [-1, 1] onto the robot's ±1.5 m/s and rad/s
            a = np.clip(a, -1.0, 1.0) * ACTION_LIMIT
        o = self.core.step(a[0], a[1])
        return self._obs(o), o.reward, o.terminated, o.truncated, self._info(o, self.core.task)


class TurtleBotRescueDiscreteEnv(_RescueBase):
    """TurtleBotRescueDiscrete-v0: ([d], [ω]/12) or ([d], [β]/12, [ζ]/12) -> F/L/R, Q reward (module doc)."""

    def __init__(
        self, task: Any = 1, config: EnvConfig | dict | None = None, render_mode: str | None = None, state: str = "2d"
    ):
        super().__init__(task, config, render_mode)
        if state not in ("2d", "3d"):
            raise ValueError(f"state must be '2d' or '3d', got {state!r}")
        self.state = state
        n_d = self.config.distance_bins
        dims = [n_d, ANGLE_BINS] if state == "2d" else [n_d, ANGLE_BINS, ANGLE_BINS]
        self.observation_space = spaces.MultiDiscrete(dims)
        self.action_space = spaces.Discrete(3)

    def _obs(self, o: StepOutcome) -> np.ndarray:
        d_bin, omega_bin, beta_bin, zeta_bin = o.bins
        values = (d_bin, omega_bin) if self.state == "2d" else (d_bin, beta_bin, zeta_bin)
        return np.array(values, dtype=np.int64)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        o = self._reset_core(seed, options, "discrete")
        return self._obs(o), self._info(o, self.core.task)

    def step(self, action):
        o = self.core.step_discrete(int(action) if isinstance(action, np.integer | np.ndarray) else action)
        return self._obs(o), o.reward, o.terminated, o.truncated, self._info(o, self.core.task)


class TurtleBotRescueFamilyEnv(TurtleBotRescueEnv):
    """TurtleBotRescueFamily-v0: a task of the `rescue` family per reset, the `rich` inputs observed (module
    docstring)."""

    def __init__(
        self,
        config: EnvConfig | dict | None = None,
        render_mode: str | None = None,
        catalog_seed: int = 0,
        family_size: int = 100,
    ):
        from services.world_control.tasks import TaskCatalog  # the catalog is world_control's

        if family_size < 1:
            raise ValueError(f"family_size must be >= 1, got {family_size}")
        self.catalog, self.family_size = TaskCatalog(seed=catalog_seed, family="rescue"), family_size
        super().__init__(self.catalog.get(6), config, render_mode)
        high = np.array([self.d_max, 180.0, 3.0, 15.0, ACTION_LIMIT, ACTION_LIMIT, 1.0], np.float32)
        low = np.array([0.0, -180.0, -3.0, -15.0, -ACTION_LIMIT, -ACTION_LIMIT, 0.0], np.float32)
        self.observation_space = spaces.Box(low, high, dtype=np.float32)

    def _obs(self, o: StepOutcome) -> np.ndarray:
        values = (*o.reading, *o.odometry, *o.applied, 1.0 if o.visible else 0.0)
        return np.clip(np.array(values, dtype=np.float32), self.observation_space.low, self.observation_space.high)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super(TurtleBotRescueEnv, self).reset(seed=seed)  # seeds np_random before the task is drawn
        options = dict(options or {})
        task = options.get("task")
        if task is None or (isinstance(task, int) and not isinstance(task, bool)):
            index = int(self.np_random.integers(6, 6 + self.family_size)) if task is None else task
            options["task"] = self.catalog.get(index)
        o = self._reset_core(None, options, "continuous")
        return self._obs(o), self._info(o, self.core.task)
