"""Configuration of the environment core. Validated at construction: a bad value fails fast, naming
the field."""

from __future__ import annotations

from typing import Literal, get_args

from pydantic import BaseModel, ConfigDict, Field, model_validator

from schemas.messages import ACTION_LIMIT, MAX_EPISODE_STEPS

Reward = Literal["paper", "progress", "exit"]
REWARD_OPTIONS: tuple[str, ...] = get_args(Reward)


class DiscreteAction(BaseModel):
    """One of the Q-learning actions: a (v_l, v_ω) command held for `EnvConfig.discrete_hold` ticks."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)
    linear: float = Field(ge=-ACTION_LIMIT, le=ACTION_LIMIT, description="m/s")
    angular: float = Field(ge=-ACTION_LIMIT, le=ACTION_LIMIT, description="rad/s, CCW positive")


class EnvConfig(BaseModel):
    """Everything the environment core can be told. Defaults follow the paper and docs/environment.md."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    physics_hz: int = Field(240, ge=10, le=10_000, description="physics rate, Hz (pybullet fixed time step)")
    control_hz: int = Field(10, ge=1, le=1_000, description="control rate, Hz; physics_hz must be a multiple")
    max_steps: int = Field(200, ge=1, le=MAX_EPISODE_STEPS, description="continuous-mode step limit (control steps)")
    max_discrete_steps: int = Field(100, ge=1, le=MAX_EPISODE_STEPS, description="discrete-mode limit (decisions)")
    start_distance: tuple[float, float] = Field((1.5, 3.0), description="start distance to target range, m")
    target_margin: float = Field(0.5, ge=0.0, description="minimum distance of start and target to the edge, m")
    motor_force: float = Field(10.0, gt=0.0, le=1000.0, description="wheel motor torque limit, N·m")
    friction_mode: Literal["robot", "gazebo_world"] = Field("robot", description="(μ1, μ2) mapping, friction.py")
    wheel_mu_cap: float | None = Field(None, gt=0.0, description="gazebo_world: cap μ at the wheel's own μ")
    reward_reading: Literal["signed", "literal"] = Field(
        "signed", description="signed: |ω| tests on (-180,180] (docs/environment.md); literal: ω in [0,360), ω < x"
    )
    reward: Reward = Field(
        "paper",
        description="continuous-mode reward: paper (+100 / -0.5|v_l|); progress (paper + Φ(s') - Φ(s), "
        "Φ = -(10 d + 5 |ω|)); exit (paper, and leaving the arena costs -0.5|v_l| for every step left); "
        "docs/learning.md",
    )
    distance_bins: int = Field(8, ge=2, le=1000, description="number of [d] bins; the last holds the rest")
    pg_success_distance: float = Field(0.55, gt=0.0, description="PG success needs d below this, m")
    pg_success_angle: float = Field(0.2, gt=0.0, description="PG success needs |ω| below this, rad")
    forward: DiscreteAction = Field(DiscreteAction(linear=0.5, angular=0.0), description="action F")
    left: DiscreteAction = Field(DiscreteAction(linear=0.1, angular=1.0), description="action L")
    right: DiscreteAction = Field(DiscreteAction(linear=0.1, angular=-1.0), description="action R")
    discrete_hold: int = Field(5, ge=1, le=1000, description="control ticks one discrete action lasts")
    settle_substeps: int = Field(12, ge=0, le=10_000, description="physics steps with motors at zero on reset")

    @model_validator(mode="after")
    def _consistent(self) -> EnvConfig:
        if self.physics_hz % self.control_hz:
            raise ValueError(f"physics_hz ({self.physics_hz}) must be a multiple of control_hz ({self.control_hz})")
        lo, hi = self.start_distance
        if not 0.0 < lo <= hi:
            raise ValueError(f"start_distance must satisfy 0 < low <= high, got {self.start_distance}")
        return self

    @property
    def substeps(self) -> int:
        """Physics steps per control step."""
        return self.physics_hz // self.control_hz

    @property
    def discrete_actions(self) -> tuple[DiscreteAction, DiscreteAction, DiscreteAction]:
        """(Forward, Left, Right), indexed 0, 1, 2."""
        return self.forward, self.left, self.right
