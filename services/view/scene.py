"""What the live view draws (docs/view.md): pure, no zenoh, no rerun. Messages in, `Log` records out.

Entities, per robot `R`:

| entity                      | archetype     | what                                                        |
|-----------------------------|---------------|-------------------------------------------------------------|
| `R/arena/bounds`            | LineStrips2D  | the arena's edge (each task change)                         |
| `R/arena/patches`           | Boxes2D       | the task's terrain patches, coloured by kind                |
| `R/arena/obstacles`         | LineStrips2D  | the task's boxes, outlined (they may be rotated)            |
| `R/arena/target`            | Points2D      | the target (each episode)                                   |
| `R/arena/robot`             | Arrows2D      | the pose, one per StepResult: the robot and its heading     |
| `R/arena/path`              | LineStrips2D  | this episode's path, a strip per stretch of one driver      |
| `R/velocity/{command,applied}/{linear,angular}` | Scalars | asked (the Trajectory's, teleop's) and applied |
| `R/reward`                  | Scalars       | each step's reward                                          |
| `R/episode/{steps,success}` | Scalars       | each finished episode: its control steps, 1 if it succeeded |
| `evaluation/task_<i>/R`     | Scalars       | success of the evaluation block so far (0-1), per episode   |
| `learner/{theta,basis}`     | Tensor        | the newest policy's θ (2, n), and L (PG-ELLA, LPG-FTW)      |
| `learner/code`, `learner/task` | BarChart, Scalars | its task's code s_t in L; which task that policy is for |
| `events`                    | TextLog       | task switches, swaps, takeovers, restarts, resent trajectories |

The arena is drawn as a map, x right and y up: rerun's 2D space has y down, so y is negated here.
Robot-bound records carry the robot's simulation clock (continuous across episodes, as in the MCAP
recordings); the learner's and the events' carry only the wall clock, which the sink adds to every record.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from schemas.messages import EpisodeMetrics, PolicyParams, StepResult, TaskSpec, Trajectory
from services.environment.config import EnvConfig
from services.recording.ros2_frames import NS, PATCH_COLOURS, RobotClock

DRIVER_COLOURS = {"agent": (255, 120, 0), "teleop": (0, 150, 255)}  # the path's stretches; the browser test reads these
OTHER_DRIVER = (200, 200, 200)  # a driver the schema may name later
PATH_S = 0.25  # wall s between redraws of the path (the episode's whole strip each time; and at its end)
TARGET_COLOUR, BOUNDS_COLOUR, OBSTACLE_COLOUR = (230, 30, 30), (90, 90, 90), (110, 110, 120)
SEEN_SEQS = 4096  # trajectory seqs remembered per agent run, to tell a resend from a new one
KEPT_TASKS = 64  # TaskSpecs a robot keeps by index
KEPT_EPISODES = 4  # episodes whose state times a robot keeps, for its commands that come with the Trajectory


@dataclass(frozen=True)
class Log:
    """One record for rerun: `entity`, the archetype's name in `rerun` and its arguments; `sim_s`, the robot's
    simulation clock in s (None: wall clock only)."""

    entity: str
    kind: str
    fields: dict
    sim_s: float | None = None


def xy(x: float, y: float) -> tuple[float, float]:
    """A point of the arena in rerun's 2D space (y down)."""
    return (x, -y)


def event(text: str, level: str = "INFO") -> Log:
    return Log("events", "TextLog", {"text": text, "level": level})


def arena(robot: str, task: TaskSpec, sim_s: float) -> list[Log]:
    """The arena's edge, patches and obstacles of `task` for `robot`."""
    h = task.arena_half_extent
    out = [Log(f"{robot}/arena/bounds", "LineStrips2D", {
        "strips": [[xy(-h, -h), xy(h, -h), xy(h, h), xy(-h, h), xy(-h, -h)]],
        "colors": [BOUNDS_COLOUR], "radii": [0.03]}, sim_s)]  # fmt: skip
    out.append(Log(f"{robot}/arena/patches", "Boxes2D", {
        "mins": [xy(p.x_min, p.y_max) for p in task.patches],
        "sizes": [(p.x_max - p.x_min, p.y_max - p.y_min) for p in task.patches],
        "colors": [(*(round(255 * c) for c in PATCH_COLOURS[p.kind]), 150) for p in task.patches],
        "labels": [p.kind for p in task.patches]}, sim_s))  # fmt: skip
    outlines = []
    for b in task.obstacles:
        c, s = math.cos(b.yaw), math.sin(b.yaw)
        corners = [(sx * b.length / 2, sy * b.width / 2) for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1), (-1, -1))]
        outlines.append([xy(b.x + c * u - s * v, b.y + s * u + c * v) for u, v in corners])
    box = {"strips": outlines, "colors": [OBSTACLE_COLOUR] * len(outlines), "radii": [0.04]}
    out.append(Log(f"{robot}/arena/obstacles", "LineStrips2D", box, sim_s))
    return out


@dataclass
class RobotScene:
    """One robot's view: its clock, this episode's path, who drives, the task on show."""

    robot: str
    control_hz: int = EnvConfig().control_hz
    clock: RobotClock = field(init=False)
    path: list[tuple[str, list[tuple[float, float]]]] = field(default_factory=list)  # (driver, points) stretches
    driver: str = ""
    task_index: int | None = None
    task_on_show: TaskSpec | None = None
    heard_tasks: dict[int | None, TaskSpec] = field(default_factory=dict)  # heard on env/world, by index
    sim_s: float = 0.0
    takeovers: int = 0  # teleop taking the robot from the agent
    path_drawn: float = -math.inf  # wall s of the last redraw
    times: dict[int, list[float]] = field(default_factory=dict)  # episode -> each state's clock, the last few

    def __post_init__(self) -> None:
        self.clock = RobotClock(NS // self.control_hz)

    def world(self, task: TaskSpec) -> list[Log]:
        """A task heard on env/world. It may come before or after its episode's first state (two keys,
        no order between them): it is drawn with the first state of an episode on its index, or at once
        when that episode has begun."""
        self.heard_tasks.pop(task.index, None)  # the newest at the end: the oldest go first
        self.heard_tasks[task.index] = task
        for old in list(self.heard_tasks)[:-KEPT_TASKS]:
            del self.heard_tasks[old]
        if self.task_index is not None and task.index == self.task_index:
            return self._show(task)
        return []

    def _show(self, task: TaskSpec | None) -> list[Log]:
        if task is None or task == self.task_on_show:
            return []
        self.task_on_show = task
        return arena(self.robot, task, self.sim_s)

    def step(self, result: StepResult, now: float = 0.0) -> list[Log]:
        """The records of one StepResult; `now`, the wall clock (s), paces the path's redraws."""
        r, out = self.robot, []
        self.sim_s = self.clock.at(result) / NS
        pose, target = result.observation.pose, result.observation.target
        if result.step == 0:
            self.path = []
            self.times[result.episode] = []
            for old in sorted(self.times)[:-KEPT_EPISODES]:
                del self.times[old]
            if result.task_index != self.task_index:
                task = self.heard_tasks.get(result.task_index)
                name = f" ({task.name})" if task is not None else ""
                was = "" if self.task_index is None else f" after task {self.task_index}"
                out.append(event(f"{r}: task {result.task_index}{name}{was}"))
                self.task_index = result.task_index
            out += self._show(self.heard_tasks.get(result.task_index))
            out.append(Log(f"{r}/arena/target", "Points2D", {"positions": [xy(target.x, target.y)],
                           "colors": [TARGET_COLOUR], "radii": [0.15]}, self.sim_s))  # fmt: skip
        if result.controlled_by != self.driver:
            if self.driver:
                taken = result.controlled_by == "teleop"
                self.takeovers += int(taken)
                verb = "takes over" if taken else "hands back to the agent"
                out.append(event(f"{r}: teleop {verb} (episode {result.episode}, step {result.step})", "WARN"))
            self.driver = result.controlled_by
        if not self.path or self.path[-1][0] != self.driver:
            start = self.path[-1][1][-1:] if self.path else []  # a new stretch starts where the last ended
            self.path.append((self.driver, list(start)))
        self.path[-1][1].append(xy(pose.x, pose.y))
        self.times.setdefault(result.episode, []).append(self.sim_s)
        colour = DRIVER_COLOURS.get(self.driver, OTHER_DRIVER)
        out.append(Log(f"{r}/arena/robot", "Arrows2D", {
            "origins": [xy(pose.x, pose.y)], "vectors": [xy(0.4 * math.cos(pose.yaw), 0.4 * math.sin(pose.yaw))],
            "colors": [colour], "radii": [0.06]}, self.sim_s))  # fmt: skip
        ended = result.terminated or result.truncated
        if now - self.path_drawn >= PATH_S or ended:
            self.path_drawn = now
            out.append(self._path())
        if ended:  # one row per finished episode: what a reader counts whole episodes by
            out.append(Log(f"{r}/episode/steps", "Scalars", {"scalars": result.step}, self.sim_s))
            out.append(Log(f"{r}/episode/success", "Scalars", {"scalars": float(result.success)}, self.sim_s))
        if result.step > 0:
            out.append(Log(f"{r}/velocity/applied/linear", "Scalars", {"scalars": result.applied_linear}, self.sim_s))
            out.append(Log(f"{r}/velocity/applied/angular", "Scalars", {"scalars": result.applied_angular}, self.sim_s))
            out.append(Log(f"{r}/reward", "Scalars", {"scalars": result.reward}, self.sim_s))
        return out

    def commands(self, episode: int, actions) -> list[Log]:
        """An episode's commands (H, 2) from its Trajectory, each at the time of the state it led to (as
        the applied velocity); nothing when that episode's states were not seen (or are forgotten)."""
        times = self.times.get(episode, [])
        if len(times) < len(actions) + 1:
            return []
        r, out = self.robot, []
        for (linear, angular), t in zip(actions, times[1:], strict=False):
            out.append(Log(f"{r}/velocity/command/linear", "Scalars", {"scalars": float(linear)}, t))
            out.append(Log(f"{r}/velocity/command/angular", "Scalars", {"scalars": float(angular)}, t))
        return out

    def command(self, linear: float, angular: float) -> list[Log]:
        """A velocity asked of the robot by teleop (a Twist), at the robot's clock now."""
        r = self.robot
        return [Log(f"{r}/velocity/command/linear", "Scalars", {"scalars": linear}, self.sim_s),
                Log(f"{r}/velocity/command/angular", "Scalars", {"scalars": angular}, self.sim_s)]  # fmt: skip

    def _path(self) -> Log:
        strips = [points for _, points in self.path if len(points) >= 2]
        colours = [DRIVER_COLOURS.get(d, OTHER_DRIVER) for d, points in self.path if len(points) >= 2]
        return Log(f"{self.robot}/arena/path", "LineStrips2D", {"strips": strips, "colors": colours, "radii": [0.05]},
                   self.sim_s)  # fmt: skip


@dataclass
class Scene:
    """The whole view: every robot's scene, evaluation blocks, the learner's policies, and the events that
    no single message states (a swap, a restart, a resend)."""

    control_hz: int = EnvConfig().control_hz
    robots: dict[str, RobotScene] = field(default_factory=dict)
    blocks: dict[str, tuple[tuple[int, str], int, int]] = field(default_factory=dict)  # robot -> (task, phase), n, won
    algorithm: str | None = None  # of the last policy heard
    runs: dict[str, str] = field(default_factory=dict)  # robot -> its agent's run id
    seqs: dict[tuple[str, str], list[int]] = field(default_factory=dict)
    gone: set[str] = field(default_factory=set)  # liveliness keys that went away
    counts: dict[str, int] = field(default_factory=lambda: {"restarts": 0, "resent": 0, "swaps": 0})

    def robot(self, robot: str) -> RobotScene:
        if robot not in self.robots:
            self.robots[robot] = RobotScene(robot, self.control_hz)
        return self.robots[robot]

    def step(self, result: StepResult, now: float = 0.0) -> list[Log]:
        return self.robot(result.robot).step(result, now)

    def metrics(self, m: EpisodeMetrics) -> list[Log]:
        """An evaluation episode: its block's success so far, per task; a training one ends the block."""
        if not m.evaluation:
            self.blocks.pop(m.robot, None)
            return []
        key = (m.task_index, m.evaluation)
        block, n, won = self.blocks.get(m.robot, (key, 0, 0))
        if block != key:
            n, won = 0, 0
        n, won = n + 1, won + int(m.success)
        self.blocks[m.robot] = (key, n, won)
        entity = f"evaluation/task_{m.task_index}/{m.robot}"
        return [Log(entity, "Scalars", {"scalars": won / n}, self.robot(m.robot).sim_s)]

    def policy(self, p: PolicyParams) -> list[Log]:
        out = []
        if self.algorithm is not None and p.algorithm != self.algorithm:
            self.counts["swaps"] += 1
            out.append(event(f"learner: policies now from {p.algorithm} (was {self.algorithm})", "WARN"))
        self.algorithm = p.algorithm
        out.append(Log("learner/task", "Scalars", {"scalars": p.task_index}))  # whose θ the panels show now
        if p.theta is not None:
            out.append(Log("learner/theta", "Tensor", {"data": p.theta, "dim_names": ("action", "feature")}))
        if p.latent_basis is not None:
            out.append(Log("learner/basis", "Tensor", {"data": p.latent_basis, "dim_names": ("weight", "column")}))
        if p.latent_code is not None:
            out.append(Log("learner/code", "BarChart", {"values": p.latent_code}))
        return out

    def trajectory(self, t: Trajectory) -> list[Log]:
        """A Trajectory heard: its commands, drawn once; a seq its agent run already sent is a resend (the
        learner's receipt did not come: it was lost); a new run id on a robot is its agent restarted."""
        robot, run, seq, out = t.robot, t.run, t.seq, []
        if robot in self.runs and self.runs[robot] != run:
            out.append(event(f"{robot}: agent restarted (run {run})", "WARN"))
        self.runs[robot] = run
        seen = self.seqs.setdefault((robot, run), [])
        if seq in seen:
            self.counts["resent"] += 1
            out.append(event(f"{robot}: trajectory {seq} resent (its receipt did not come)", "WARN"))
        else:
            seen.append(seq)
            del seen[:-SEEN_SEQS]
            out += self.robot(robot).commands(t.episode, t.actions)
        return out

    def liveliness(self, key: str, alive: bool) -> list[Log]:
        """A service's token: going is a fault, coming back a restart, a new one a service up."""
        name = "/".join(key.split("/")[-2:])
        if not alive:
            self.gone.add(key)
            return [event(f"{name} went away", "WARN")]
        if key in self.gone:
            self.gone.discard(key)
            self.counts["restarts"] += 1
            return [event(f"{name} back (restarted)", "WARN")]
        return [event(f"{name} up")]
