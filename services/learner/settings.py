"""The learners' hyper-parameters from a TOML file and `--set` overrides, checked before anything starts.

A file has one table per algorithm, each optional (every key is a field of that learner's config):

    [reinforce]            # services.learner.gaussian_pg.PGConfig
    step_rule = "kl"
    epsilon = 0.1
    [enac]                 # PGConfig too
    batch_size = 20
    [pgpe]                 # PGConfig too: parameter_sigma, pgpe_alpha, batch_size (2: one twin pair)
    parameter_sigma = 0.2
    [cma-es]               # PGConfig too: cma_sigma (σ₀), cma_population (λ; 0 the default)
    cma_sigma = 0.5
    [pg-ella]              # PGELLAConfig: k, mu, lam, base ("reinforce" | "enac" | "pgpe"), zero_shot
    base = "enac"
    [pg-ella.pg]           # the base learner's PGConfig
    epsilon = 0.1
    [lpg-ftw]              # LPGFTWConfig: k, mu, lam, base, gradient_term, update_tasks, zero_shot
    k = 4
    [lpg-ftw.pg]           # its base learner's PGConfig
    features = "rich"
    [q-learning]           # QConfig
    alpha = 0.1

`--set enac.epsilon=0.2` or `--set pg-ella.pg.batch_size=10` overrides one key; values are read as TOML
(numbers, strings in quotes or bare, `[0.1, 0.2]` arrays). A bad name or value is a ValueError naming it.

In code a learner's settings are one typed object, `LearnerSettings` (the algorithm and its config): the
experiments build it once, make the learner from it in process (`make`), and hand it to a learner service
as its `--config` file (`to_toml`), which reads back the same object.
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import MISSING, dataclass, fields, is_dataclass
from pathlib import Path
from typing import Any

from schemas.messages import ALGORITHM_NAMES
from services.learner import algorithms
from services.learner.enac import ENAC
from services.learner.gaussian_pg import PGConfig
from services.learner.lpg_ftw_basis import LPGFTWConfig
from services.learner.pg_ella import PGELLAConfig
from services.learner.pgpe import PGPE
from services.learner.q_learning import QConfig

ALGORITHMS = ALGORITHM_NAMES  # the wire's names (schemas/messages.py), the one list of learners


def _q_config(values: dict) -> QConfig:
    known = {f.name for f in fields(QConfig)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValueError(f"unknown Q-learning setting(s) {unknown}; known: {', '.join(sorted(known))}")
    return QConfig(**values)


_BUILDERS = {
    "q-learning": _q_config,
    "reinforce": PGConfig.from_dict,
    "enac": lambda values: PGConfig.from_dict(values, ENAC.default_config),
    "pg-ella": PGELLAConfig.from_dict,
    "lpg-ftw": LPGFTWConfig.from_dict,
    "pgpe": lambda values: PGConfig.from_dict(values, PGPE.default_config),
    "cma-es": PGConfig.from_dict,
}


def _parse_value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text  # a bare word: a string such as kl or enac


def apply_override(tables: dict, assignment: str) -> None:
    """Apply one `algorithm.key[.key]=value` to the nested tables in place."""
    path, sep, value = assignment.partition("=")
    parts = path.strip().split(".")
    if not sep or len(parts) < 2 or not all(parts):
        raise ValueError(f"--set {assignment!r}: expected algorithm.key=value, e.g. enac.epsilon=0.2")
    if parts[0] not in ALGORITHMS:
        raise ValueError(f"--set {assignment!r}: unknown algorithm {parts[0]!r}; one of {', '.join(ALGORITHMS)}")
    table = tables.setdefault(parts[0], {})
    for part in parts[1:-1]:
        table = table.setdefault(part, {})
    table[parts[-1]] = _parse_value(value.strip())


def learner_factories(config_file: Path | None = None, overrides: tuple[str, ...] = ()) -> dict[str, dict]:
    """{algorithm: {"config": its config}} for `LearnerCore(factories=...)`. ValueError names what is wrong."""
    tables: dict[str, Any] = {}
    if config_file is not None:
        try:
            tables = tomllib.loads(Path(config_file).read_text())
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise ValueError(f"{config_file}: cannot read the learner config ({exc})") from exc
    unknown = sorted(set(tables) - set(ALGORITHMS))
    if unknown:
        raise ValueError(f"{config_file}: unknown algorithm table(s) {unknown}; one of {', '.join(ALGORITHMS)}")
    for assignment in overrides:
        apply_override(tables, assignment)
    out = {}
    for name, values in tables.items():
        try:
            out[name] = {"config": _BUILDERS[name](values)}
        except (TypeError, ValueError) as exc:
            raise ValueError(f"[{name}]: {exc}") from exc
    return out


@dataclass(frozen=True)
class LearnerSettings:
    """What a learner runs: `algorithm` (one of ALGORITHMS) with `config`, its settings (PGConfig,
    PGELLAConfig, LPGFTWConfig or QConfig, the one that algorithm takes)."""

    algorithm: str
    config: Any

    def __post_init__(self) -> None:
        if self.algorithm not in ALGORITHMS:
            raise ValueError(f"unknown algorithm {self.algorithm!r}; one of {', '.join(ALGORITHMS)}")
        expected = type(_BUILDERS[self.algorithm]({}))
        if type(self.config) is not expected:
            raise ValueError(f"{self.algorithm} takes a {expected.__name__}, got a {type(self.config).__name__}")

    def make(self):
        """The learner these settings describe, new."""
        return algorithms.make(self.algorithm, config=self.config)

    def factories(self) -> dict[str, dict]:
        """`LearnerCore(factories=...)`'s form: {algorithm: {"config": config}}."""
        return {self.algorithm: {"config": self.config}}

    def to_toml(self) -> str:
        """The learner's `--config` file: one table, `[algorithm]` (and `[algorithm.pg]`), every field."""
        return _toml_tables(self.algorithm, self.config)

    @classmethod
    def from_file(cls, path: Path, algorithm: str) -> LearnerSettings:
        """The settings of `algorithm` a `--config` file holds (its defaults where the file has no table)."""
        config = learner_factories(path).get(algorithm, {}).get("config")
        return cls(algorithm, config if config is not None else _BUILDERS[algorithm]({}))


def _toml_value(value: Any, where: str) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)  # inf, -inf and nan are TOML's spellings too
    if isinstance(value, str):
        return json.dumps(value)  # a JSON string is a TOML basic string
    if isinstance(value, tuple | list):
        return "[" + ", ".join(_toml_value(v, where) for v in value) + "]"
    raise ValueError(f"{where}: a {type(value).__name__} has no TOML form")


def _toml_tables(name: str, config: Any) -> str:
    """`[name]` with every field of the dataclass `config`; a nested dataclass as its own `[name.field]`. A
    field at None is left out (TOML has no null), which is sound only where None is the default."""
    lines, nested = [f"[{name}]"], []
    for f in fields(config):
        value = getattr(config, f.name)
        if is_dataclass(value):
            nested.append(_toml_tables(f"{name}.{f.name}", value))
        elif value is None:
            default = f.default_factory() if f.default_factory is not MISSING else f.default
            if default is not None:
                raise ValueError(f"[{name}] {f.name} = None cannot be written: TOML has no null, and its default "
                                 f"is {default!r}")  # fmt: skip
        else:
            lines.append(f"{f.name} = {_toml_value(value, f'[{name}] {f.name}')}")
    return "\n".join(lines) + "\n" + "".join("\n" + t for t in nested)
