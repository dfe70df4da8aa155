"""`sarl world_control` / `python -m services.world_control`: its options and start-up."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from services.options import ConfigError, connect_option, endpoints, option, parse_options
from services.runtime import ServiceRuntime, setup_logging
from services.session import SessionConfig
from services.world_control.service import SERVICE, WorldControlService
from services.world_control.tasks import ALL_FAMILIES, DEFAULT_FAMILY, LAYOUTS, TERRAINS, TaskCatalog, load_task_file


@dataclass(frozen=True)
class WorldControlOptions:
    connect: str | None = connect_option()
    seed: int = option(0, "seed of the sampled task family")
    family: str = option(DEFAULT_FAMILY, "sampled task family (tasks.py)", choices=ALL_FAMILIES)
    terrain: str = option("none", "terrain layout", choices=TERRAINS)
    obstacles: str = option("none", "obstacle layout", choices=LAYOUTS)
    tasks_file: Path | None = option(None, "JSON list of TaskSpecs (each with its index) that replace the catalog's")

    def catalog(self) -> TaskCatalog:
        try:
            own = load_task_file(self.tasks_file) if self.tasks_file else None
            return TaskCatalog(
                seed=self.seed, terrain=self.terrain, obstacles=self.obstacles, family=self.family, own=own
            )
        except ValueError as exc:
            raise ConfigError(str(exc)) from None

    def __post_init__(self) -> None:
        self.catalog()  # a bad seed or tasks file fails here, named


def run(opts: WorldControlOptions) -> int:
    setup_logging()
    with ServiceRuntime(SERVICE, "0", SessionConfig.from_env(connect=endpoints(opts.connect))) as rt:
        WorldControlService(rt, opts.catalog()).run()
    return 0


def main(argv: list[str] | None = None) -> int:
    return run(parse_options(WorldControlOptions, argv, "sarl world_control", "serve and apply the task catalog"))
