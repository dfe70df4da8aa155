"""The wire contract: one frozen pydantic model per message.

Every model forbids extra fields, refuses NaN and infinity in floats, and states units in the field
descriptions. On the wire a message is a msgpack map keyed by these field names (see `schemas.codec`).
Angles: ω (omega) is the counter-clockwise angle from the robot's heading to the target, in degrees,
signed in (-180, 180]; β (beta) the world angle of the robot→target vector and ζ (zeta) the robot's
world heading, both in degrees in [0, 360).
"""

from __future__ import annotations

import hashlib
import math
from typing import Annotated, Any, ClassVar, Literal, get_args

from pydantic import BaseModel, ConfigDict, Field, StringConstraints, model_validator

from schemas.arrays import array_field, values_equal

#: The paper clips both action components to this magnitude (m/s for v_l, rad/s for v_ω).
ACTION_LIMIT = 1.5
#: Number of 12-degree angle bins in a full turn.
ANGLE_BINS = 30
#: The largest count (episode, step, seq, version) on the wire: msgpack and numpy carry int64, and a
#: count one past an unbounded value would not encode.
MAX_COUNT = 2**63 - 1
#: The largest task index: a key carries it as at most 10 ASCII digits (schemas/keys.py).
MAX_TASK_INDEX = 2**31 - 1
#: The longest episode an environment can be told to run (`EnvConfig.max_steps`), control steps: the
#: learner's default limit on what it learns from (`sarl learner --max-steps`).
MAX_EPISODE_STEPS = 100_000

RobotId = Annotated[
    str,
    StringConstraints(pattern=r"^[A-Za-z0-9_-]{1,32}$"),
    Field(description="robot id, a key-expression chunk: letters, digits, '_' or '-' (default 'tb0')"),
]
#: The learners, by their wire name: the one definition every registry and CLI choice derives from.
Algorithm = Literal["q-learning", "reinforce", "pg-ella", "enac", "lpg-ftw", "pgpe", "cma-es"]
ALGORITHM_NAMES: tuple[str, ...] = get_args(Algorithm)
EpisodeMode = Literal["continuous", "discrete"]
PolicySource = Literal["learned", "user", "mix", "random", "teleop"]
#: Which evaluation an episode belongs to: "" a training episode; "user" θ_u alone, "start" the policy a
#: task starts from, "end" the policy it ends with, each run deterministically on the evaluation starts;
#: "check" a train-to-criterion check of the task's policy, on check starts of their own (`Stage.criterion`),
#: "user-check" θ_u on those starts; "during" the task's policy between its start and end (`Stage.evaluate_every`).
EvaluationPhase = Literal["", "user", "start", "end", "check", "user-check", "during"]
#: preempted: a higher-priority velocity source (teleop) took the robot over (services/environment/mux.py)
TruncationReason = Literal["", "step_limit", "left_arena", "preempted"]
Controller = Literal["agent", "teleop"]
#: Why a query was not answered with its reply (`ErrorReply.code`), a closed set a client can act on:
#: busy and unavailable are worth asking again (the server's inbox is full; nobody answered in time, or a
#: service the server forwards to did not); teleop_holds means wait until teleop lets go of the robot;
#: wrong_task means apply the episode's task again (the environment runs another), then reset; the
#: others are final for this request (invalid: malformed or out of bounds; not_found: no such task or
#: policy; refused: valid, but not in this state; internal: the server failed on it).
ErrorCode = Literal["busy", "unavailable", "teleop_holds", "wrong_task", "invalid", "not_found", "refused", "internal"]
ERROR_CODES: tuple[str, ...] = get_args(ErrorCode)


class Message(BaseModel):
    """Common configuration of every wire model (frozen, no extra fields, finite floats)."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False, validate_default=True)
    #: The largest payload `schemas.codec.decode` parses, bytes: far above what a valid message needs and
    #: far below zenoh's 64 MiB, so a flood of huge payloads costs a length check, not a parse.
    max_bytes: ClassVar[int] = 64 * 1024

    def __eq__(self, other: object) -> bool:  # ndarray-aware; pydantic's would raise on arrays
        return type(self) is type(other) and values_equal(self.__dict__, other.__dict__)  # type: ignore[union-attr]

    __hash__ = None  # type: ignore[assignment]  # fields may hold arrays


# ----------------------------------------------------------------------------------------- motion


class Vector3(Message):
    """geometry_msgs/Vector3."""

    x: float = Field(0.0, description="x component (m/s for linear, rad/s for angular)")
    y: float = Field(0.0, description="y component (m/s for linear, rad/s for angular)")
    z: float = Field(0.0, description="z component (m/s for linear, rad/s for angular)")


class Twist(Message):
    """geometry_msgs/Twist: a velocity command. A differential drive uses linear.x and angular.z."""

    linear: Vector3 = Field(default_factory=Vector3, description="linear velocity, m/s, robot frame")
    angular: Vector3 = Field(default_factory=Vector3, description="angular velocity, rad/s, robot frame")


class Pose2D(Message):
    """A planar pose in the world frame."""

    x: float = Field(description="x position, m")
    y: float = Field(description="y position, m")
    yaw: float = Field(0.0, description="heading, rad, counter-clockwise from the world x axis")


class Point2D(Message):
    """A point in the world frame."""

    x: float = Field(description="x position, m")
    y: float = Field(description="y position, m")


class Action(Message):
    """One control decision of the agent, answered by one StepResult (lockstep mode)."""

    robot: RobotId = "tb0"
    episode: int = Field(ge=0, le=MAX_COUNT, description="episode number this action belongs to")
    step: int = Field(ge=0, le=MAX_COUNT, description="index of this action within the episode, from 0")
    linear: float = Field(0.0, description="v_l, forward speed command, m/s (clipped to ±1.5 by the env)")
    angular: float = Field(0.0, description="v_ω, turn-rate command, rad/s, CCW positive (clipped to ±1.5)")
    discrete: int | None = Field(
        None, ge=0, le=2, description="discrete action 0 Forward, 1 Left, 2 Right; if set, linear/angular are ignored"
    )


# ------------------------------------------------------------------------------------ environment


class Observation(Message):
    """The robot's view of the target, continuous and discretized (paper §2.1, docs/environment.md): what its
    sensors read (a task's sensor factors make d and ω differ from the truth; `pose` and `target` are the
    truth, for the record, not for the policy)."""

    d: float = Field(ge=0.0, description="distance robot→target as read, m")
    omega_deg: float = Field(ge=-180.0, le=180.0, description="ω as read, CCW angle heading→target, deg, (-180, 180]")
    beta_deg: float = Field(ge=0.0, lt=360.0, description="β, world angle of the robot→target vector, deg")
    zeta_deg: float = Field(ge=0.0, lt=360.0, description="ζ, world heading of the robot, deg")
    d_bin: int = Field(ge=0, description="[d]: round(d), capped at the last distance bin")
    omega_bin: int = Field(ge=0, lt=ANGLE_BINS, description="[ω]/12: round(ω/12) mod 30")
    beta_bin: int = Field(ge=0, lt=ANGLE_BINS, description="[β]/12: round(β/12) mod 30")
    zeta_bin: int = Field(ge=0, lt=ANGLE_BINS, description="[ζ]/12: round(ζ/12) mod 30")
    pose: Pose2D = Field(description="ground-truth robot pose (base_link on the ground)")
    target: Point2D = Field(description="target position")
    # Readings beyond (d, ω) for a richer policy (docs/family.md); their defaults are what an old sender means.
    target_visible: bool = Field(True, description="the target is in sight; when not, d and ω hold their last reading")
    odom_linear: float = Field(0.0, description="forward speed by wheel odometry, m/s")
    odom_angular: float = Field(0.0, description="turn rate by wheel odometry, rad/s, CCW positive")
    previous_linear: float = Field(0.0, description="the previous command's v_l as the environment took it, m/s")
    previous_angular: float = Field(0.0, description="the previous command's v_ω as the environment took it, rad/s")


class ResetRequest(Message):
    """Start a new episode (query `sarl/<robot>/env/reset`); answered by a StepResult with step 0."""

    robot: RobotId = "tb0"
    episode: int = Field(ge=0, le=MAX_COUNT, description="episode number to start")
    seed: int = Field(ge=0, le=2**63 - 1, description="seed of the episode's start pose and target draw")
    mode: EpisodeMode = Field("continuous", description="continuous: PG reward and actions; discrete: Q-learning")
    start: Pose2D | None = Field(None, description="fixed start pose instead of a random draw")
    target: Point2D | None = Field(None, description="fixed target position instead of a random draw")
    max_steps: int | None = Field(None, ge=1, le=100_000, description="step limit override (control steps)")
    task_digest: str = Field(
        "",
        max_length=64,
        pattern=r"^[0-9a-f]*$",
        description="TaskSpec.digest() of the task the episode is for: refused (`wrong_task`) if the environment "
        "runs another (it restarted on its default, say); empty: whatever task it runs",
    )


class StepResult(Message):
    """The environment's answer to a reset or an action."""

    robot: RobotId = "tb0"
    episode: int = Field(ge=0, le=MAX_COUNT, description="episode number")
    step: int = Field(ge=0, le=MAX_COUNT, description="control steps taken so far in this episode (0 after reset)")
    observation: Observation
    reward: float = Field(description="reward of the last step under the episode's mode (0 after reset)")
    terminated: bool = Field(description="target reached (an MDP terminal state)")
    truncated: bool = Field(description="episode cut short: step limit, left the arena, or preempted")
    success: bool = Field(description="success test of the episode's mode holds in this state")
    truncation_reason: TruncationReason = Field("", description="why truncated, empty if not")
    applied_linear: float = Field(0.0, description="v_l actually applied after clipping, m/s")
    applied_angular: float = Field(0.0, description="v_ω actually applied after clipping, rad/s")
    sim_time: float = Field(0.0, ge=0.0, description="simulated time since reset, s")
    distance_driven: float = Field(0.0, ge=0.0, description="path length driven since reset, m")
    task_index: int | None = Field(
        None, ge=0, le=MAX_TASK_INDEX, description="index of the task in force, if it has one"
    )
    controlled_by: Controller = Field("agent", description="whose commands drive the robot: agent or teleop")


# ------------------------------------------------------------------------------------------ tasks


class TerrainPatch(Message):
    """An axis-aligned ground region with its own friction (sand, carpet, ...)."""

    kind: Literal["sand", "carpet", "custom"] = Field("custom", description="what the patch stands for")
    x_min: float = Field(description="lower x edge, m")
    y_min: float = Field(description="lower y edge, m")
    x_max: float = Field(description="upper x edge, m")
    y_max: float = Field(description="upper y edge, m")
    mu1: float = Field(ge=0.0, description="Gazebo μ1 on the patch (rolling direction), dimensionless")
    mu2: float = Field(ge=0.0, description="Gazebo μ2 on the patch (axle direction), dimensionless")

    @model_validator(mode="after")
    def _ordered(self) -> TerrainPatch:
        if not (self.x_min < self.x_max and self.y_min < self.y_max):
            raise ValueError("patch needs x_min < x_max and y_min < y_max")
        return self


class Obstacle(Message):
    """A static box on the ground (a wall segment or a block)."""

    x: float = Field(description="centre x, m")
    y: float = Field(description="centre y, m")
    yaw: float = Field(0.0, description="rotation about z, rad")
    length: float = Field(gt=0.0, le=100.0, description="extent along its own x axis, m")
    width: float = Field(gt=0.0, le=100.0, description="extent along its own y axis, m")
    height: float = Field(0.3, gt=0.0, le=10.0, description="height, m")


#: The order of a task's descriptor (TaskSpec.descriptor; docs/family.md): the ground's friction as log10 μ,
#: the share of the arena each patch kind covers, then the robot, mission and sensor factors in their units
#: (a time limit and a visible range that are not set read as 200 steps and 30 m).
DESCRIPTOR_FIELDS: tuple[str, ...] = (
    "log10_mu1", "log10_mu2", "sand_share", "carpet_share", "wheel_gain_left", "wheel_gain_right",
    "bearing_offset", "latency_steps", "payload", "time_limit", "noise_d", "noise_omega", "visible_range",
    "dropout_rate", "dropout_steps",
)  # fmt: skip


def descriptor_field(description: str):
    """A task descriptor: empty, or one finite value per DESCRIPTOR_FIELDS (`check_descriptor` the length)."""
    return Field((), max_length=len(DESCRIPTOR_FIELDS), description=description)


def check_descriptor(values: tuple[float, ...]) -> None:
    """ValueError, one line, when a descriptor is neither empty nor len(DESCRIPTOR_FIELDS) long."""
    if values and len(values) != len(DESCRIPTOR_FIELDS):
        raise ValueError(
            f"descriptor has {len(values)} values, expected {len(DESCRIPTOR_FIELDS)} ({', '.join(DESCRIPTOR_FIELDS)}) "
            "or none"
        )


class TaskSpec(Message):
    """One task: ground friction in Gazebo's (μ1, μ2) sense, plus optional terrain and obstacles.

    μ1 acts along the wheels' rolling direction and μ2 along the axle (docs/friction.md). Values above
    about 2 saturate traction for this robot, so (100, 50) and (5, 5) are physically the same task.
    """

    max_bytes: ClassVar[int] = 1024 * 1024

    index: int | None = Field(None, ge=0, le=MAX_TASK_INDEX, description="catalog index (paper tasks 1-5), if any")
    name: str = Field("", max_length=64, description="human-readable name")
    mu1: float = Field(ge=0.0, le=1e6, description="Gazebo μ1, rolling direction, dimensionless")
    mu2: float = Field(ge=0.0, le=1e6, description="Gazebo μ2, axle direction, dimensionless")
    arena_half_extent: float = Field(5.0, gt=1.0, le=100.0, description="arena is the square |x|,|y| <= this, m")
    patches: tuple[TerrainPatch, ...] = Field((), max_length=64, description="terrain patches; later ones win")
    obstacles: tuple[Obstacle, ...] = Field((), max_length=256, description="static boxes")
    # The task factors (docs/family.md): each off at its default, so a task of the paper runs as it always has.
    wheel_gain_left: float = Field(
        1.0,
        ge=0.3,
        le=1.0,
        description="robot: the left wheel achieves this share of its commanded rate (a worn wheel)",
    )
    wheel_gain_right: float = Field(1.0, ge=0.3, le=1.0, description="robot: the same for the right wheel")
    bearing_offset: float = Field(
        0.0, ge=-0.6, le=0.6, description="robot: the bearing sensor reads ω plus this, rad (a miscalibrated camera)"
    )
    latency_steps: int = Field(
        0, ge=0, le=3, description="robot: a command takes effect this many control steps after it is sent"
    )
    payload: float = Field(0.0, ge=0.0, le=5.0, description="robot: extra mass carried on the base, kg")
    time_limit: int | None = Field(
        None,
        ge=10,
        le=1000,
        description="mission: control steps an episode has to reach the target (default: the env's)",
    )
    arrival_turn_rate: float | None = Field(
        None,
        gt=0.0,
        le=10.0,
        description="mission: success also asks the robot to turn slower than this as it reaches the target, "
        "rad/s, so that spinning past it does not count (default: any rate; continuous mode)",
    )
    noise_d: float = Field(0.0, ge=0.0, le=0.5, description="sensors: std of the Gaussian noise on the d reading, m")
    noise_omega: float = Field(
        0.0, ge=0.0, le=0.5, description="sensors: std of the Gaussian noise on the ω reading, rad"
    )
    visible_range: float | None = Field(
        None, gt=0.0, le=30.0, description="sensors: beyond this distance the target is not seen, m (default: always)"
    )
    dropout_rate: float = Field(
        0.0, ge=0.0, le=0.5, description="sensors: chance per control step that the target drops out of sight"
    )
    dropout_steps: int = Field(0, ge=0, le=30, description="sensors: control steps a dropout lasts")
    descriptor: tuple[float, ...] = descriptor_field(
        "the task's factors as one vector in the order of DESCRIPTOR_FIELDS (set by world_control; empty when "
        "unknown). The robot's policy never sees it"
    )

    def digest(self) -> str:
        """A fingerprint of every field (16 hex digits): two specs have one digest only if they are equal.
        JSON keeps a float's shortest exact form, so a spec has one digest on either side of the wire."""
        return hashlib.sha256(self.model_dump_json().encode()).hexdigest()[:16]

    @model_validator(mode="after")
    def _descriptor_length(self) -> TaskSpec:
        check_descriptor(self.descriptor)
        return self

    @model_validator(mode="after")
    def _inside_arena(self) -> TaskSpec:
        h = self.arena_half_extent
        for i, p in enumerate(self.patches):
            if min(p.x_min, p.y_min) < -h or max(p.x_max, p.y_max) > h:
                raise ValueError(f"patches[{i}] extends outside the arena |x|,|y| <= {h} m")
        for i, o in enumerate(self.obstacles):
            c, s = math.cos(o.yaw), math.sin(o.yaw)
            for sx, sy in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
                lx, ly = sx * o.length / 2, sy * o.width / 2
                if max(abs(o.x + c * lx - s * ly), abs(o.y + s * lx + c * ly)) > h + 1e-9:
                    raise ValueError(f"obstacles[{i}] extends outside the arena |x|,|y| <= {h} m")
        return self


class TaskRequest(Message):
    """Ask world_control for a task (query `sarl/<robot>/world/task`); answered by the TaskSpec it applied."""

    index: int = Field(
        ge=1, le=MAX_TASK_INDEX, description="task index: 1-5 the paper's tasks, above that the sampled family"
    )
    robot: RobotId = Field("tb0", description="environment to apply the task to: the robot of the key it is sent on")
    apply: bool = Field(True, description="apply the task's dynamics to the environment, not only describe it")


# ------------------------------------------------------------------------------------- experience


#: The columns of Trajectory.readings: the Observation fields of the same names (a bool as 0 or 1).
READING_FIELDS = ("odom_linear", "odom_angular", "previous_linear", "previous_angular", "target_visible")


class CheckTag(Message):
    """What an episode of a train-to-criterion stage is to the learner, which never learns from it
    (docs/lifelong.md, "Train to criterion", "Over the services"): one of a round of `round` episodes, a
    check of the task's deterministic policy (`check`), of θ_u on the same starts (`user`), or a fresh
    rollout of the trained policy for the fold (`fold`), after the task's `trained` training trajectories.
    A check round that succeeds on at least `criterion` of its episodes solves the task; one at `cap`
    trajectories that does not ends it unsolved. A fold round carries the agent's verdict (`solved`)."""

    kind: Literal["check", "user", "fold"]
    trained: int = Field(ge=0, le=MAX_COUNT, description="the task's training trajectories before the episode")
    round: int = Field(ge=1, le=1000, description="episodes of the episode's round (check starts, fold rollouts)")
    index: int = Field(ge=0, le=999, description="the episode's place in its round")
    criterion: float = Field(gt=0.0, le=1.0, description="share of a check round's starts that solves the task")
    cap: int = Field(ge=1, le=MAX_COUNT, description="training trajectories at which an unsolved task ends")
    solved: bool = Field(False, description="a fold round's: the task met its criterion")

    @model_validator(mode="after")
    def _in_round(self) -> CheckTag:
        if self.index >= self.round:
            raise ValueError(f"index {self.index} is outside a round of {self.round} episodes")
        return self


class Trajectory(Message):
    """One episode of experience, as arrays. H = number of actions taken (at most 100,000: 80 bytes a step).

    | field            | shape    | meaning                                                   |
    |------------------|----------|-----------------------------------------------------------|
    | states           | (H+1, 2) | (d m, ω deg) before each action, then the final state     |
    | discrete_states  | (H+1, 4) | ([d], [ω]/12, [β]/12, [ζ]/12)                              |
    | actions          | (H, 2)   | (v_l m/s, v_ω rad/s) as sampled by the policy, unclipped  |
    | action_indices   | (H,)     | discrete action (0 F, 1 L, 2 R), -1 for continuous        |
    | rewards          | (H,)     | reward after each action                                  |
    | readings         | (H+1, 5) | odom v, odom ω, previous v_l, previous v_ω, target visible (optional) |
    """

    max_bytes: ClassVar[int] = 16 * 1024 * 1024  # MAX_EPISODE_STEPS steps at 80 bytes, and room

    robot: RobotId = "tb0"
    episode: int = Field(ge=0, le=MAX_COUNT, description="episode number on this robot")
    seq: int = Field(
        ge=0, le=MAX_COUNT, description="trajectory sequence number within the agent's run, from 0, no gaps"
    )
    run: str = Field("", max_length=64, description="id of the agent run (process start); seq restarts with it")
    task_index: int = Field(ge=0, le=MAX_TASK_INDEX, description="task the episode ran on")
    mode: EpisodeMode = "continuous"
    policy_source: PolicySource = Field("learned", description="which policy acted")
    policy_algorithm: Algorithm | None = Field(None, description="algorithm of the learned policy that acted")
    policy_version: int = Field(
        -1, ge=-1, le=MAX_COUNT, description="version of the policy parameters used, -1 if none"
    )
    states: array_field("float64", 2)
    discrete_states: array_field("int64", 2)
    actions: array_field("float64", 2)
    action_indices: array_field("int64", 1)
    rewards: array_field("float64", 1)
    readings: array_field("float64", 2) | None = Field(
        None, description="(H+1, 5) the Observation's readings beyond (d, ω) (READING_FIELDS); none from an old sender"
    )
    terminated: bool
    truncated: bool
    success: bool
    truncation_reason: TruncationReason = Field("", description="why truncated, empty if not")
    distance_driven: float = Field(0.0, ge=0.0, description="path length driven in the episode, m")
    task_descriptor: tuple[float, ...] = descriptor_field(
        "the descriptor of the task the episode ran on (TaskSpec.descriptor, as world_control sent it); empty "
        "when unknown"
    )
    parameter_noise: array_field("float64", 1) | None = Field(
        None,
        description="(m,) z of a parameter-exploring episode: it ran θ + B z deterministically "
        "(PolicyParams.parameter_sigma, noise_basis); none for action noise",
    )
    check: CheckTag | None = Field(
        None, description="a train-to-criterion episode the learner judges by and never learns from (CheckTag); "
        "none for a training episode"
    )  # fmt: skip

    @model_validator(mode="after")
    def _shapes(self) -> Trajectory:
        check_descriptor(self.task_descriptor)
        h = self.rewards.shape[0]
        expect = {
            "states": ((h + 1, 2), self.states.shape),
            "discrete_states": ((h + 1, 4), self.discrete_states.shape),
            "actions": ((h, 2), self.actions.shape),
            "action_indices": ((h,), self.action_indices.shape),
        }
        if self.readings is not None:
            expect["readings"] = ((h + 1, len(READING_FIELDS)), self.readings.shape)
        for name, (want, got) in expect.items():
            if want != got:
                raise ValueError(f"{name} has shape {got}, expected {want} for {h} rewards")
        return self

    @property
    def horizon(self) -> int:
        return int(self.rewards.shape[0])


class Demonstration(Message):
    """A user's teleoperated episode (the paper's user trajectories, §5.1.1). N = recorded steps."""

    max_bytes: ClassVar[int] = 16 * 1024 * 1024

    robot: RobotId = "tb0"
    task_index: int | None = Field(None, ge=0, le=MAX_TASK_INDEX, description="task the demonstration was recorded on")
    states: array_field("float64", 2) = Field(description="(N, 2): (d m, ω deg) when each command was sent")
    discrete_states: array_field("int64", 2) = Field(description="(N, 4): ([d], [ω]/12, [β]/12, [ζ]/12)")
    twists: array_field("float64", 2) = Field(description="(N, 2): (linear.x m/s, angular.z rad/s) sent")
    action_indices: array_field("int64", 1) = Field(description="(N,): nearest of F/L/R, -1 for a stop")
    success: bool = Field(False, description="the target was reached")

    @model_validator(mode="after")
    def _shapes(self) -> Demonstration:
        n = self.action_indices.shape[0]
        for name, cols in (("states", 2), ("discrete_states", 4), ("twists", 2)):
            if getattr(self, name).shape != (n, cols):
                raise ValueError(f"{name} has shape {getattr(self, name).shape}, expected {(n, cols)}")
        return self


# ---------------------------------------------------------------------------------------- learner


class PolicyQuery(Message):
    """The optional payload of a policy query (get `sarl/learner/policy/*/<task>`): what the asker knows of
    the task, so a learner can answer a task it never met from its descriptor (zero-shot)."""

    descriptor: tuple[float, ...] = descriptor_field("the task's TaskSpec.descriptor; empty when unknown")

    @model_validator(mode="after")
    def _descriptor_length(self) -> PolicyQuery:
        check_descriptor(self.descriptor)
        return self


class PolicyParams(Message):
    """Parameters of a learned policy for one task (published on `sarl/learner/policy/<alg>/<task>`).

    PG policies: a ~ N(θ φ(s), diag σ²) with θ of shape (2, n_features); Q-learning: a greedy table.
    """

    max_bytes: ClassVar[int] = 4 * 1024 * 1024  # a 3-D Q table (8 x 30 x 30, 3) is 173 KiB

    algorithm: Algorithm
    task_index: int = Field(ge=0, le=MAX_TASK_INDEX)
    version: int = Field(ge=0, le=MAX_COUNT, description="increases with every update the learner publishes")
    features: str = Field("", max_length=64, description="name of the feature map φ the θ rows apply to")
    theta: array_field("float64", 2) | None = Field(None, description="(2, n_features) PG weights")
    sigma: array_field("float64", 1) | None = Field(None, description="(2,) PG exploration std (m/s, rad/s)")
    q_table: array_field("float64", 2) | None = Field(None, description="(n_states, 3) Q values")
    state_kind: Literal["2d", "3d"] | None = Field(None, description="Q-learning state: 2-D or 3-D discrete")
    p_random: float = Field(0.0, ge=0.0, le=1.0, description="Q exploration: random-action probability p")
    q_user: float = Field(0.0, ge=0.0, le=1.0, description="Q exploration: user-policy probability q")
    parameter_sigma: float = Field(
        0.0,
        ge=0.0,
        le=10.0,
        description="PG exploration in θ (PGPE): each episode runs the mean policy at "
        "θ + B z, z ~ N(0, parameter_sigma² I), with no action noise; 0: action noise (sigma) as before",
    )
    noise_basis: array_field("float64", 2) | None = Field(
        None, description="(2 n_features, m) B, the directions z moves vec θ in (action-major); none: the identity"
    )
    noise_mirror: array_field("float64", 1) | None = Field(
        None, description="(m,) run z = -noise_mirror instead of a fresh draw (the antithetic twin of an episode)"
    )

    latent_basis: array_field("float64", 2) | None = Field(
        None, description="(2 n_features, k) L of θ = L s (PG-ELLA, LPG-FTW), for viewers; none: a single-task learner"
    )
    latent_code: array_field("float64", 1) | None = Field(None, description="(k,) s_t, this task's code in L, if any")

    @model_validator(mode="after")
    def _latent(self) -> PolicyParams:
        if self.latent_basis is None:
            if self.latent_code is not None:
                raise ValueError("latent_code needs latent_basis")
            return self
        if self.theta is not None and self.latent_basis.shape[0] != self.theta.size:
            raise ValueError(f"latent_basis has {self.latent_basis.shape[0]} rows, theta {self.theta.size} weights")
        if self.latent_code is not None and self.latent_code.shape != (self.latent_basis.shape[1],):
            raise ValueError(f"latent_code has shape {self.latent_code.shape}, L {self.latent_basis.shape[1]} columns")
        return self

    @model_validator(mode="after")
    def _parameter_noise(self) -> PolicyParams:
        if self.noise_basis is None and self.noise_mirror is None:
            return self
        if self.theta is None or self.parameter_sigma == 0.0:
            raise ValueError("noise_basis and noise_mirror need theta and a positive parameter_sigma")
        m = self.theta.size if self.noise_basis is None else self.noise_basis.shape[1]
        if self.noise_basis is not None and self.noise_basis.shape[0] != self.theta.size:
            raise ValueError(f"noise_basis has {self.noise_basis.shape[0]} rows, theta {self.theta.size} weights")
        if self.noise_mirror is not None and self.noise_mirror.shape != (m,):
            raise ValueError(f"noise_mirror has shape {self.noise_mirror.shape}, expected ({m},)")
        return self


class LearnerCommand(Message):
    """A query on `sarl/learner/control`."""

    command: Literal["status", "checkpoint", "swap"]
    algorithm: Algorithm | None = Field(None, description="target of a swap")
    path: str | None = Field(
        None,
        max_length=64,
        description="'checkpoint': the name of a checkpoint inside the learner's checkpoint directory "
        "(<checkpoint-dir>/named/<name>; no path); none: the checkpoint directory itself",
    )

    @model_validator(mode="after")
    def _swap_needs_target(self) -> LearnerCommand:
        if self.command == "swap" and self.algorithm is None:
            raise ValueError("swap needs 'algorithm'")
        return self


class LearnerStatus(Message):
    """The learner's reply to every LearnerCommand."""

    ok: bool = True
    active: Algorithm
    trajectories_consumed: int = Field(ge=0, le=MAX_COUNT)
    consumed_per_robot: dict[str, int] = Field(default_factory=dict)
    tasks_seen: tuple[int, ...] = ()
    policy_version: int = Field(ge=0, le=MAX_COUNT)
    carried_over: tuple[str, ...] = Field((), description="state kept across the last swap")
    checkpoint_path: str | None = None
    message: str = ""
    # The exactly-once ledger's counts (docs/reliability.md, "Nothing lost"); 0 from a learner before them.
    duplicates: int = Field(0, ge=0, le=MAX_COUNT, description="trajectories taken already, dropped")
    lost: int = Field(0, ge=0, le=MAX_COUNT, description="sequence numbers given up: never to be learned from")
    awaiting_resend: int = Field(0, ge=0, le=MAX_COUNT, description="sequence numbers missing below a taken one")
    stale: int = Field(0, ge=0, le=MAX_COUNT, description="on-policy episodes of an older policy, not learned from")


#: The most sequence numbers one TrajectoryAck lists.
MAX_ACKED = 1024


class TrajectoryAck(Message):
    """The learner's receipt for an agent run's trajectories (`sarl/<robot>/learner/ack`): every seq below
    `applied_through` and each of `seqs` is taken, applied (durably, when the learner has a checkpoint
    directory) or refused for good, so the agent may forget them. Sent for every trajectory taken,
    duplicates included, so that a lost receipt is made good by the agent's resend (docs/reliability.md,
    "Nothing lost"). With `busy`, the learner took nothing: the trajectories it holds waiting already
    reach its byte cap, so it refused some of this robot's unread (run "", nothing acknowledged); the agent
    keeps them and backs its resends off."""

    robot: RobotId = "tb0"
    run: str = Field(max_length=64, description="the agent run (Trajectory.run) the receipt is for")
    applied_through: int = Field(ge=0, le=MAX_COUNT, description="every seq below this is applied")
    seqs: tuple[Annotated[int, Field(ge=0, le=MAX_COUNT)], ...] = Field(
        (), max_length=MAX_ACKED, description="taken seqs at or above applied_through"
    )
    busy: bool = Field(False, description="nothing taken: the learner refused trajectories unread; resend later")


class ServiceStatus(Message):
    """A running service's own account (query `sarl/status/<service>/<instance>`; `sarl status`)."""

    service: str = Field(max_length=64)
    instance: str = Field(max_length=64)
    pid: int = Field(ge=0, le=MAX_COUNT)
    uptime_s: float = Field(ge=0.0, description="seconds since the service started")
    dropped: dict[str, int] = Field(default_factory=dict, description="messages dropped, by cause")
    last_error: str = Field("", max_length=4096, description="the newest drop or error, with its age")
    figures: dict[str, int] = Field(default_factory=dict, description="the service's own counters")
    restarts: dict[str, int] = Field(default_factory=dict, description="supervisor only: restarts per child")


class ErrorReply(Message):
    """Every queryable's answer when it does not answer with its reply: a zenoh error reply whose payload is
    this map, `{"code": ..., "text": ...}` (docs/wire.md). Clients decide on `code`; `text` is for people."""

    code: ErrorCode = Field(description="what kind of failure (ErrorCode): the only part a client acts on")
    text: str = Field("", max_length=4096, description="what went wrong, for a person to read")


class EpisodeMetrics(Message):
    """Per-episode summary published by the agent."""

    robot: RobotId = "tb0"
    episode: int = Field(ge=0, le=MAX_COUNT)
    task_index: int = Field(ge=0, le=MAX_TASK_INDEX)
    algorithm: Algorithm | None = None
    policy_source: PolicySource = "learned"
    policy_version: int = Field(-1, ge=-1, le=MAX_COUNT)
    steps: int = Field(ge=0, le=MAX_COUNT)
    total_reward: float = Field(description="undiscounted return")
    success: bool
    final_d: float = Field(ge=0.0, description="distance to target at the end, m")
    final_omega_deg: float = Field(ge=-180.0, le=180.0, description="ω at the end, deg")
    distance_driven: float = Field(ge=0.0, description="path length, m")
    truncation_reason: TruncationReason = ""
    evaluation: EvaluationPhase = Field(
        "", description="'' training; else user, start, during, end, check or user-check (deterministic)"
    )


#: Every wire model, for `sarl schema` and tests.
ALL_MESSAGES: tuple[type[Message], ...] = (
    Vector3,
    Twist,
    Pose2D,
    Point2D,
    Action,
    Observation,
    ResetRequest,
    StepResult,
    TerrainPatch,
    Obstacle,
    TaskSpec,
    TaskRequest,
    CheckTag,
    Trajectory,
    Demonstration,
    PolicyQuery,
    PolicyParams,
    LearnerCommand,
    LearnerStatus,
    TrajectoryAck,
    ServiceStatus,
    ErrorReply,
    EpisodeMetrics,
)


def json_schemas() -> dict[str, Any]:
    """JSON Schema of every message, keyed by model name."""
    return {m.__name__: m.model_json_schema() for m in ALL_MESSAGES}
