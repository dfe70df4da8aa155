"""Key expressions of the wire contract: one `KeySpec` per key, declared beside the models they carry.

`KEY_SPACE` is the single definition. The key builders below (`env_state(robot)`, ...), the README's key
table (`sarl schema --markdown`), `schemas/topology.toml` (which names these specs) and the services'
declared entities (checked against the topology by `services.runtime`) all derive from it.

Everything lives under ``sarl/``. A placeholder chunk is validated when a key is built: robot ids are
letters, digits, '_' or '-' (1-32 characters), algorithms one of the wire's `ALGORITHM_NAMES`, task
indices ASCII decimal integers in [0, 2**31).
"""

from __future__ import annotations

import re
import string
from dataclasses import dataclass
from typing import Literal

from schemas import messages as m

ROOT = "sarl"
DEFAULT_ROBOT = "tb0"
MAX_TASK_INDEX = m.MAX_TASK_INDEX
_CHUNK = re.compile(r"^[A-Za-z0-9_-]{1,32}$")
_DIGITS = re.compile(r"^[0-9]{1,10}$")  # ASCII only: str.isdigit() also accepts '١' and '²'


def _chunk(value: str, what: str) -> str:
    if not isinstance(value, str) or not _CHUNK.match(value):
        raise ValueError(f"{what} {value!r} is not a valid key chunk (letters, digits, '_', '-', 1-32 chars)")
    return value


def _task_chunk(chunk: str) -> int:
    """A task index read from a key chunk: ASCII decimal digits, in range."""
    if not _DIGITS.match(chunk):
        raise ValueError(f"task index {chunk!r} is not an ASCII decimal integer")
    return int(_task(int(chunk)))


def _task(value: int) -> str:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_TASK_INDEX:
        raise ValueError(f"task index must be an integer in [0, {MAX_TASK_INDEX}], got {value!r}")
    return str(value)


def _algorithm(value: str) -> str:
    if value not in m.ALGORITHM_NAMES:
        raise ValueError(f"unknown algorithm {value!r}; one of {', '.join(m.ALGORITHM_NAMES)}")
    return value


_VALIDATORS = {
    "robot": lambda v: _chunk(v, "robot"),
    "service": lambda v: _chunk(v, "service"),
    "instance": lambda v: _chunk(v, "instance"),
    "algorithm": _algorithm,
    "task": _task,
}


@dataclass(frozen=True)
class KeySpec:
    """One key of the wire contract. `pattern` has ``{placeholder}`` chunks (robot, algorithm, task,
    service, instance); `request`/`reply` name the message models it carries."""

    name: str
    pattern: str
    kind: Literal["pub/sub", "query", "liveliness"]
    request: str
    reply: str
    description: str

    @property
    def placeholders(self) -> tuple[str, ...]:
        return tuple(f for _, f, _, _ in string.Formatter().parse(self.pattern) if f)

    @property
    def display(self) -> str:
        """The pattern as documentation writes it: ``sarl/<robot>/env/state``."""
        return self.pattern.replace("{", "<").replace("}", ">")

    def key(self, **parts: object) -> str:
        """The concrete key; every placeholder must be given and valid (ValueError otherwise)."""
        missing = set(self.placeholders) - set(parts)
        if missing or set(parts) - set(self.placeholders):
            raise ValueError(f"key {self.name} needs exactly {self.placeholders}, got {sorted(parts)}")
        return self.pattern.format(**{k: _VALIDATORS[k](v) for k, v in parts.items()})

    def selector(self, **parts: object) -> str:
        """A key expression with the given placeholders filled and every other one a ``*`` wildcard."""
        unknown = set(parts) - set(self.placeholders)
        if unknown:
            raise ValueError(f"key {self.name} has no placeholder {sorted(unknown)}")
        filled = {p: (_VALIDATORS[p](parts[p]) if parts.get(p) not in (None, "*") else "*") for p in self.placeholders}
        return self.pattern.format(**filled)

    def parse(self, key: str) -> dict[str, str]:
        """The placeholder chunks of a key matching this spec (a chunk may be a ``*`` wildcard)."""
        want, got = self.pattern.split("/"), str(key).split("/")
        if len(want) != len(got):
            raise ValueError(f"expected {self.display}, got {key}")
        parts = {}
        for w, g in zip(want, got, strict=True):
            if w.startswith("{"):
                parts[w[1:-1]] = g
            elif w != g:
                raise ValueError(f"expected {self.display}, got {key}")
        return parts


KEY_SPACE: tuple[KeySpec, ...] = (
    KeySpec(
        "env_cmd_vel",
        f"{ROOT}/{{robot}}/env/cmd_vel",
        "pub/sub",
        m.Twist.__name__,
        "",
        "velocity command stream (teleop); real-time mode, latest wins, zero after 0.5 s",
    ),
    KeySpec(
        "env_action",
        f"{ROOT}/{{robot}}/env/action",
        "pub/sub",
        m.Action.__name__,
        "",
        "agent action; lockstep mode steps once per action",
    ),
    KeySpec(
        "env_state",
        f"{ROOT}/{{robot}}/env/state",
        "pub/sub",
        m.StepResult.__name__,
        "",
        "result of every reset and step",
    ),
    KeySpec(
        "env_world",
        f"{ROOT}/{{robot}}/env/world",
        "pub/sub",
        m.TaskSpec.__name__,
        "",
        "the task in effect (arena, patches, obstacles), at every reset and task change: for listeners",
    ),
    KeySpec(
        "env_reset",
        f"{ROOT}/{{robot}}/env/reset",
        "query",
        m.ResetRequest.__name__,
        m.StepResult.__name__,
        "start an episode",
    ),
    KeySpec(
        "env_task",
        f"{ROOT}/{{robot}}/env/task",
        "query",
        m.TaskSpec.__name__,
        m.TaskSpec.__name__,
        "apply a task's dynamics (sent by world_control)",
    ),
    KeySpec(
        "agent_trajectory",
        f"{ROOT}/{{robot}}/agent/trajectory",
        "pub/sub",
        m.Trajectory.__name__,
        "",
        "one finished episode",
    ),
    KeySpec(
        "agent_metrics",
        f"{ROOT}/{{robot}}/agent/metrics",
        "pub/sub",
        m.EpisodeMetrics.__name__,
        "",
        "per-episode summary",
    ),
    KeySpec(
        "learner_policy",
        f"{ROOT}/learner/policy/{{algorithm}}/{{task}}",
        "pub/sub",
        m.PolicyParams.__name__,
        "",
        "policy for one task (also a queryable: get `sarl/learner/policy/*/<task>` for the current one)",
    ),
    KeySpec(
        "learner_ack",
        f"{ROOT}/{{robot}}/learner/ack",
        "pub/sub",
        m.TrajectoryAck.__name__,
        "",
        "receipt for the trajectories applied; the agent resends any without one",
    ),
    KeySpec(
        "learner_control",
        f"{ROOT}/learner/control",
        "query",
        m.LearnerCommand.__name__,
        m.LearnerStatus.__name__,
        "status, checkpoint, swap",
    ),
    KeySpec(
        "world_task",
        f"{ROOT}/{{robot}}/world/task",
        "query",
        m.TaskRequest.__name__,
        m.TaskSpec.__name__,
        "task i for this robot: apply its dynamics, reply with its TaskSpec",
    ),
    KeySpec(
        "service_status",
        f"{ROOT}/status/{{service}}/{{instance}}",
        "query",
        "",
        m.ServiceStatus.__name__,
        "a service's drops by cause, last error and counters (`sarl status`)",
    ),
    KeySpec(
        "alive",
        f"{ROOT}/alive/{{service}}/{{instance}}",
        "liveliness",
        "",
        "",
        "presence of each running service",
    ),
)
KEYS: dict[str, KeySpec] = {spec.name: spec for spec in KEY_SPACE}


# ------------------------------------------------------------------------------- key builders


def env_cmd_vel(robot: str = DEFAULT_ROBOT) -> str:
    return KEYS["env_cmd_vel"].key(robot=robot)


def env_action(robot: str = DEFAULT_ROBOT) -> str:
    return KEYS["env_action"].key(robot=robot)


def env_state(robot: str = DEFAULT_ROBOT) -> str:
    return KEYS["env_state"].key(robot=robot)


def env_world(robot: str = DEFAULT_ROBOT) -> str:
    return KEYS["env_world"].key(robot=robot)


def env_reset(robot: str = DEFAULT_ROBOT) -> str:
    return KEYS["env_reset"].key(robot=robot)


def env_task(robot: str = DEFAULT_ROBOT) -> str:
    return KEYS["env_task"].key(robot=robot)


def agent_trajectory(robot: str = DEFAULT_ROBOT) -> str:
    return KEYS["agent_trajectory"].key(robot=robot)


def agent_metrics(robot: str = DEFAULT_ROBOT) -> str:
    return KEYS["agent_metrics"].key(robot=robot)


def learner_ack(robot: str = DEFAULT_ROBOT) -> str:
    return KEYS["learner_ack"].key(robot=robot)


def learner_policy(algorithm: str, task_index: int) -> str:
    """PolicyParams for one task: ``sarl/learner/policy/<algorithm>/<task>``."""
    return KEYS["learner_policy"].key(algorithm=algorithm, task=task_index)


def learner_policy_query(task_index: int) -> str:
    """Selector for the current policy of a task under whichever algorithm is active."""
    return KEYS["learner_policy"].selector(task=task_index)


def robot_of_trajectory_key(key: str) -> str:
    """The robot whose agent published on a trajectory key; ValueError for another key."""
    return _chunk(KEYS["agent_trajectory"].parse(key)["robot"], "robot")


def parse_policy_key(key: str) -> tuple[str | None, int]:
    """(algorithm or None for a ``*`` wildcard, task index) of a policy key or query; ValueError otherwise."""
    parts = KEYS["learner_policy"].parse(key)
    algorithm = None if parts["algorithm"] == "*" else _algorithm(parts["algorithm"])
    return algorithm, _task_chunk(parts["task"])


def world_task(robot: str = DEFAULT_ROBOT) -> str:
    """world_control's task query for one robot: ``sarl/<robot>/world/task`` (per robot, so the router can
    keep one robot's identity from changing another's task)."""
    return KEYS["world_task"].key(robot=robot)


def service_status(service: str, instance: str = "0") -> str:
    """Status queryable of one service instance: ``sarl/status/<service>/<instance>``."""
    return KEYS["service_status"].key(service=service, instance=instance)


def alive(service: str, instance: str = "0") -> str:
    """Liveliness token of one service instance: ``sarl/alive/<service>/<instance>``."""
    return KEYS["alive"].key(service=service, instance=instance)


LEARNER_CONTROL = KEYS["learner_control"].key()
WORLD_TASK_ALL = KEYS["world_task"].selector()
AGENT_TRAJECTORY_ALL = KEYS["agent_trajectory"].selector()
AGENT_METRICS_ALL = KEYS["agent_metrics"].selector()
LEARNER_POLICY_ALL = KEYS["learner_policy"].selector()
ALIVE_ALL = KEYS["alive"].selector()
SERVICE_STATUS_ALL = KEYS["service_status"].selector()


def markdown_table() -> str:
    """The key table of the README, generated from `KEY_SPACE` (`sarl schema --markdown`)."""
    rows = ["| key | kind | payload | meaning |", "|---|---|---|---|"]
    for s in KEY_SPACE:
        payload = f"{s.request or '(empty)'} → {s.reply}" if s.reply else (s.request or "—")
        rows.append(f"| `{s.display}` | {s.kind} | {payload} | {s.description} |")
    return "\n".join(rows)


def contract() -> dict:
    """The wire contract as one JSON document (`sarl schema`): every message's JSON Schema and every key."""
    return {
        "messages": m.json_schemas(),
        "keys": [
            {"key": k.display, "kind": k.kind, "request": k.request, "reply": k.reply, "description": k.description}
            for k in KEY_SPACE
        ],
    }
