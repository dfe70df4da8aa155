"""Every benchmark's options (`sarl bench NAME --help`), light to import: the command line lists them
without loading a simulator. Each benchmark's `run(...)` takes these fields as keyword arguments (or, where
a class says so, what its `arguments()` makes of them), with these defaults."""

from __future__ import annotations

from dataclasses import asdict, dataclass

from services.options import option
from services.view.main import VIEW_NICE


@dataclass(frozen=True)
class EnvOptions:
    steps: int = option(2000, "control steps per measurement")
    rounds: int = option(5, "interleaved rounds")


@dataclass(frozen=True)
class Ros2BenchOptions:
    steps: int = option(600, "control steps per block")
    rounds: int = option(5, "interleaved rounds")


@dataclass(frozen=True)
class TransportOptions:
    steps: int = option(100, "control steps per block")
    rounds: int = option(40, "interleaved blocks per variant")
    view_only: bool = option(False, "only the live view's cost: the lockstep loop with and without `sarl view`")
    view_rounds: int = option(8, "rounds of the view section (a block without the view, one with it)")
    view_nice: int = option(VIEW_NICE, "the niceness `sarl view` runs at in the view section (its default)")


@dataclass(frozen=True)
class ClusterOptions:
    jobs: int = option(8, "jobs per measurement")
    episodes: int = option(15, "episodes per job")
    rounds: int = option(5, "interleaved rounds")


@dataclass(frozen=True)
class FloodOptions:
    sections: str = option("stale,twist,oversized", "comma-separated flood kinds")
    rate: float = option(5000.0, "messages per second (oversized: 20)")
    steps: int = option(1000, "lockstep steps per block")
    rounds: int = option(6, "rounds of flooded and quiet blocks")

    def arguments(self) -> dict:
        kinds = tuple(k.strip() for k in self.sections.split(",") if k.strip())
        return {"kinds": kinds, "per_s": self.rate, "steps": self.steps, "rounds": self.rounds}


@dataclass(frozen=True)
class ChaosOptions:
    minutes: float = option(30.0, "minutes of faults (the undisturbed reference run comes first)")
    seed: int = option(0, "seeds the fault schedule and the robots' curricula")
    schedule: str | None = option(None, "a JSON list of faults ({at, kind, target, seconds}) instead of a seeded one")
    out: str | None = option(None, "where the two runs keep their logs, states and curricula (default: a new temp dir)")

    def __post_init__(self) -> None:
        if not 0 < self.minutes <= 24 * 60:
            raise ValueError(f"--minutes must be in (0, 1440], got {self.minutes}")


@dataclass(frozen=True)
class FuzzOptions:
    count: int = option(40_000, "hostile payloads")
    large: int = option(40, "big payloads after them: 8 MB trajectories, over each key's limit, two over 64 MiB")
    long: int = option(40, "valid trajectories of the longest episode last, each on a task of its own (8 MB each)")
    as_identity: str | None = option(
        None, "send as this identity under the secure profile (agent.fz0, teleop.fz0, operator, ...): an insider"
    )


@dataclass(frozen=True)
class LearningOptions:
    sections: str = option("pg,stretch,headroom,q,pg-ella", "comma-separated sections")
    seeds: int = option(5, "seeds per learning figure")
    workers: int | None = option(None, "worker processes (default: one per core)")

    def arguments(self) -> dict:
        sections = tuple(s.strip() for s in self.sections.split(",") if s.strip())
        return {"sections": sections, "seeds": self.seeds, "workers": self.workers}


@dataclass(frozen=True)
class RecordOptions:
    episodes: int = option(3, "paper-task episodes whose StepResults are recorded")
    rounds: int = option(5, "interleaved rounds")

    def __post_init__(self) -> None:
        if self.episodes < 1 or self.rounds < 1:
            raise ValueError(f"--episodes and --rounds must be at least 1, got {self.episodes} and {self.rounds}")


@dataclass(frozen=True)
class LearnerLoadOptions:
    count: int = option(2000, "trajectories replayed per algorithm")


@dataclass(frozen=True)
class PPOOptions:
    count: int = option(200_000, "environment steps per seed")
    seeds: int = option(1, "seeds")


def arguments(options) -> dict:
    """The keyword arguments of the benchmark's `run` that `options` stand for."""
    return options.arguments() if hasattr(options, "arguments") else asdict(options)


#: The options of each benchmark, by name.
OPTIONS = {
    "chaos": ChaosOptions,
    "cluster": ClusterOptions,
    "env": EnvOptions,
    "flood": FloodOptions,
    "fuzz": FuzzOptions,
    "learning": LearningOptions,
    "learner-load": LearnerLoadOptions,
    "ppo": PPOOptions,
    "record": RecordOptions,
    "ros2": Ros2BenchOptions,
    "transport": TransportOptions,
}
