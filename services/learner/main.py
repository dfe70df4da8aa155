"""`sarl learner` / `python -m services.learner`: the learner's options and start-up (a checkpoint
resumed, its journal replayed, then the service)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from schemas.messages import ALGORITHM_NAMES, MAX_EPISODE_STEPS
from services.learner.core import LearnerCore
from services.learner.journal import Journal
from services.learner.service import MAX_HELD_BYTES, SERVICE, LearnerService
from services.learner.settings import learner_factories
from services.options import ConfigError, connect_option, endpoints, option, parse_options
from services.runtime import ServiceRuntime, setup_logging
from services.session import SessionConfig

CONTROL = (
    "A running learner is controlled with `sarl learner status`, `sarl learner checkpoint [--name N]` and "
    "`sarl learner swap ALGORITHM` (each takes --connect and --timeout)."
)


@dataclass(frozen=True)
class LearnerOptions:
    algorithm: str = option("pg-ella", "the algorithm to start with (swap at run time)", choices=ALGORITHM_NAMES)
    connect: str | None = connect_option()
    checkpoint_dir: Path | None = option(
        None,
        "checkpoint directory: resumed from if it holds one, written every --checkpoint-every trajectories and "
        "on exit; every trajectory taken in between is journaled there (journal.py)",
    )
    checkpoint_every: int = option(100, "trajectories between checkpoints")
    max_steps: int = option(
        MAX_EPISODE_STEPS, "the longest trajectory learned from, steps; a longer one is receipted as refused"
    )
    max_held_mib: float = option(
        MAX_HELD_BYTES / 2**20,
        "MiB of trajectories received and not yet taken the learner holds; past it new ones are refused "
        "unread and their agent told it is busy (it resends them later)",
    )
    restore: Path | None = option(None, "start from a checkpoint directory")
    config: Path | None = option(None, "TOML file of hyper-parameters, a table per algorithm (learner/settings.py)")
    set: list[str] = option(
        (),
        "override one hyper-parameter, e.g. enac.epsilon=0.2 or pg-ella.base=reinforce (repeatable)",
        metavar="ALGORITHM.KEY=VALUE",
        repeat=True,
    )

    def factories(self) -> dict:
        """The learners' settings (learner/settings.py); ValueError naming what is wrong."""
        return learner_factories(self.config, tuple(self.set))

    def __post_init__(self) -> None:
        if self.max_steps < 1 or not self.max_held_mib > 0:
            raise ConfigError(f"--max-steps must be >= 1 and --max-held-mib > 0, got {self.max_steps} and "
                              f"{self.max_held_mib}")  # fmt: skip
        self.factories()  # a bad file or --set fails before anything starts


def open_learner(opts: LearnerOptions) -> tuple[LearnerCore, Journal | None, str]:
    """The core to start from (a checkpoint, or new) with the checkpoint directory's journal replayed into
    it, the journal, and a line saying what was resumed. ConfigError on a journal that cannot be used."""
    factories, directory = opts.factories(), opts.checkpoint_dir
    resume = opts.restore or (directory if directory and (directory / "hub.json").exists() else None)
    try:
        core = (LearnerCore.restore(resume, factories, jump=False, max_steps=opts.max_steps) if resume
                else LearnerCore(opts.algorithm, factories, opts.max_steps))  # fmt: skip
    except ValueError as exc:  # a corrupt or foreign checkpoint: no restart mends it
        raise ConfigError(f"cannot resume from {resume}: {exc}") from exc
    said = f"resumed from {resume}" if resume else ""
    if directory is None:
        if resume:
            core.jump_versions()
        return core, None, said
    journal = Journal(directory)
    if journal.log.torn:
        said += f"; cut a torn last record of {journal.log.torn} bytes off the journal"
    if journal.pending and opts.restore and Path(opts.restore).resolve() != directory.resolve():
        raise ConfigError(
            f"{journal.log.path} holds {journal.pending} trajectories taken after the checkpoint in {directory}, "
            f"not after {opts.restore}: restore from {directory}, or move the journal away"
        )
    try:
        replayed = journal.replay(core.take)
    except ValueError as exc:
        raise ConfigError(str(exc)) from exc
    if resume:
        core.jump_versions()  # after the replay, which must meet the versions its trajectories were made under
    if replayed:
        said += f"; replayed {replayed} journaled trajectories"
    return core, journal, said.lstrip("; ")


def run(opts: LearnerOptions) -> int:
    setup_logging()
    core, journal, resumed = open_learner(opts)
    with ServiceRuntime(SERVICE, "0", SessionConfig.from_env(connect=endpoints(opts.connect))) as rt:
        if resumed:
            rt.log.info("%s: %s", resumed, core.status().message)
        service = LearnerService(rt, core, opts.checkpoint_dir, opts.checkpoint_every, journal,
                                 int(opts.max_held_mib * 2**20))  # fmt: skip
        try:
            service.run()
        finally:
            service.checkpoint()
    return 0


def main(argv: list[str] | None = None) -> int:
    return run(
        parse_options(LearnerOptions, argv, "sarl learner", "fit the active algorithm, publish policies", CONTROL)
    )
