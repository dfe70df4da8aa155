"""Key expressions of the wire contract, declared beside the models they carry.

Everything lives under ``sarl/``. Services build keys only through these functions, never inline.
`KEY_SPACE` is the table the README, `sarl schema` and the topology test are generated from.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

from schemas import messages as m

ROOT = "sarl"
DEFAULT_ROBOT = "tb0"
_CHUNK = re.compile(r"^[A-Za-z0-9_-]{1,32}$")


def _chunk(value: str, what: str) -> str:
    if not _CHUNK.match(value):
        raise ValueError(f"{what} {value!r} is not a valid key chunk (letters, digits, '_', '-', 1-32 chars)")
    return value


# -------------------------------------------------------------------------------- per robot


def env_cmd_vel(robot: str = DEFAULT_ROBOT) -> str:
    """Twist stream to the environment (teleop, real-time mode)."""
    return f"{ROOT}/{_chunk(robot, 'robot')}/env/cmd_vel"


def env_action(robot: str = DEFAULT_ROBOT) -> str:
    """Action from the agent (lockstep mode): the environment steps once per action."""
    return f"{ROOT}/{_chunk(robot, 'robot')}/env/action"


def env_state(robot: str = DEFAULT_ROBOT) -> str:
    """StepResult after every reset and step."""
    return f"{ROOT}/{_chunk(robot, 'robot')}/env/state"


def env_reset(robot: str = DEFAULT_ROBOT) -> str:
    """Queryable: ResetRequest -> StepResult."""
    return f"{ROOT}/{_chunk(robot, 'robot')}/env/reset"


def env_task(robot: str = DEFAULT_ROBOT) -> str:
    """Queryable: TaskSpec -> TaskSpec (the environment applies the dynamics and echoes what it applied)."""
    return f"{ROOT}/{_chunk(robot, 'robot')}/env/task"


def agent_trajectory(robot: str = DEFAULT_ROBOT) -> str:
    """Trajectory of every finished episode."""
    return f"{ROOT}/{_chunk(robot, 'robot')}/agent/trajectory"


def agent_metrics(robot: str = DEFAULT_ROBOT) -> str:
    """EpisodeMetrics of every finished episode."""
    return f"{ROOT}/{_chunk(robot, 'robot')}/agent/metrics"


AGENT_TRAJECTORY_ALL = f"{ROOT}/*/agent/trajectory"
AGENT_METRICS_ALL = f"{ROOT}/*/agent/metrics"

# ----------------------------------------------------------------------------------- shared

LEARNER_POLICY_ALL = f"{ROOT}/learner/policy/**"
LEARNER_CONTROL = f"{ROOT}/learner/control"
WORLD_TASK = f"{ROOT}/world/task"
ALIVE_ALL = f"{ROOT}/alive/**"


def learner_policy(algorithm: str, task_index: int) -> str:
    """PolicyParams for one task: ``sarl/learner/policy/<algorithm>/<task>``."""
    if algorithm not in ("q-learning", "reinforce", "pg-ella"):
        raise ValueError(f"unknown algorithm {algorithm!r}")
    if task_index < 0:
        raise ValueError(f"task index must be >= 0, got {task_index}")
    return f"{ROOT}/learner/policy/{algorithm}/{int(task_index)}"


def learner_policy_query(task_index: int) -> str:
    """Selector for the current policy of a task under whichever algorithm is active."""
    if task_index < 0:
        raise ValueError(f"task index must be >= 0, got {task_index}")
    return f"{ROOT}/learner/policy/*/{int(task_index)}"


def task_of_policy_key(key: str) -> int:
    """The task index at the end of a ``sarl/learner/policy/<algorithm>/<task>`` key; ValueError otherwise."""
    parts = str(key).split("/")
    if len(parts) != 5 or parts[:3] != [ROOT, "learner", "policy"] or not parts[4].isdigit():
        raise ValueError(f"expected {ROOT}/learner/policy/<algorithm>/<task>, got {key}")
    return int(parts[4])


def alive(service: str, instance: str = "0") -> str:
    """Liveliness token of one service instance: ``sarl/alive/<service>/<instance>``."""
    return f"{ROOT}/alive/{_chunk(service, 'service')}/{_chunk(instance, 'instance')}"


# ------------------------------------------------------------------------------------ table


@dataclass(frozen=True)
class KeySpec:
    pattern: str
    kind: Literal["pub/sub", "query", "liveliness"]
    request: str
    reply: str
    description: str


KEY_SPACE: tuple[KeySpec, ...] = (
    KeySpec(
        "sarl/<robot>/env/cmd_vel",
        "pub/sub",
        m.Twist.__name__,
        "",
        "velocity command stream (teleop); real-time mode, latest wins, zero after 0.5 s",
    ),
    KeySpec(
        "sarl/<robot>/env/action", "pub/sub", m.Action.__name__, "", "agent action; lockstep mode steps once per action"
    ),
    KeySpec("sarl/<robot>/env/state", "pub/sub", m.StepResult.__name__, "", "result of every reset and step"),
    KeySpec("sarl/<robot>/env/reset", "query", m.ResetRequest.__name__, m.StepResult.__name__, "start an episode"),
    KeySpec(
        "sarl/<robot>/env/task",
        "query",
        m.TaskSpec.__name__,
        m.TaskSpec.__name__,
        "apply a task's dynamics (sent by world_control)",
    ),
    KeySpec("sarl/<robot>/agent/trajectory", "pub/sub", m.Trajectory.__name__, "", "one finished episode"),
    KeySpec("sarl/<robot>/agent/metrics", "pub/sub", m.EpisodeMetrics.__name__, "", "per-episode summary"),
    KeySpec("sarl/learner/policy/<algorithm>/<task>", "pub/sub", m.PolicyParams.__name__, "", "policy for one task"),
    KeySpec(LEARNER_CONTROL, "query", m.LearnerCommand.__name__, m.LearnerStatus.__name__, "status, checkpoint, swap"),
    KeySpec(
        WORLD_TASK,
        "query",
        m.TaskRequest.__name__,
        m.TaskSpec.__name__,
        "task i: apply its dynamics, reply with its TaskSpec",
    ),
    KeySpec("sarl/alive/<service>/<instance>", "liveliness", "", "", "presence of each running service"),
)
