"""`sarl experiment NAME|all`: one experiment, or all of them in order, each run (or resumed) into its
results directory with a progress bar, and the way to resume it printed on Ctrl-C (docs/experiments.md)."""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from functools import partial
from pathlib import Path

from sarl.experiments import NAMES
from services.options import option

QUICK_SEEDS = 2
LIFELONG_STUDIES = ("lifelong", "lifelong-family")


@dataclass(frozen=True)
class ExperimentOptions:
    """Checked without a simulator: a bad request is one line (exit status 2) before anything is imported."""

    name: str = option(None, f"one of {', '.join(NAMES)}, or all", positional=True)
    seeds: int | None = option(None, f"independent repetitions (default: the experiment's; {QUICK_SEEDS} with --quick)")
    workers: int = option(2, "worker processes")
    quick: bool = option(False, "the small profile (under 2 minutes each; CI runs it)")
    out: Path | None = option(None, "results directory (default experiments/<name>-<time>; must not exist)")
    resume: bool = option(False, "finish an interrupted run in --out")
    over_services: bool = option(
        False, "lifelong, lifelong-family: run every chain through sarl up (router, services, an agent), not in process"
    )
    tasks: int | None = option(
        None,
        "lifelong, lifelong-family: only the first N tasks of each seed's order (default: all: 35, 30); family: N "
        "sampled tasks (40)",
    )
    criterion: float | None = option(
        None, "lifelong-family: train each task until its policy succeeds on this share of 10 check starts "
        "(e.g. 0.9; docs/lifelong.md, \"Train to criterion\")"
    )  # fmt: skip
    check_every: int = option(10, "lifelong-family, with --criterion: trajectories between two checks")
    cap: int = option(300, "lifelong-family, with --criterion: the most trajectories a task trains for")
    family: str | None = option(None, "gone: the study on the rescue family is `sarl experiment lifelong-family`")
    interim: bool = option(False, "print the figures of the finished chains in --out and exit (a study under way)")
    ray: str | None = option(
        None,
        "run the jobs on Ray (extra `cluster`): alone, a local Ray instance of --workers CPUs; auto or "
        "HOST:PORT, a running cluster (docs/experiments.md)",
        bare="local",
        metavar="ADDRESS",
    )

    def __post_init__(self) -> None:
        if self.name != "all" and self.name not in NAMES:
            raise ValueError(f"unknown experiment {self.name!r}; choose from {', '.join(NAMES)}, or all")
        if self.seeds is not None and self.seeds < 1:
            raise ValueError(f"--seeds must be >= 1, got {self.seeds}")
        if self.workers < 1:
            raise ValueError(f"--workers must be >= 1, got {self.workers}")
        if self.family is not None:
            raise ValueError("--family is gone: the study on the rescue family is its own experiment, `sarl "
                             "experiment lifelong-family` (its results resume and compare as before)")  # fmt: skip
        if self.over_services and self.name not in LIFELONG_STUDIES:
            raise ValueError("--over-services applies to the lifelong and lifelong-family experiments only")
        if self.tasks is not None and self.name not in (*LIFELONG_STUDIES, "family"):
            raise ValueError("--tasks applies to the lifelong, lifelong-family and family experiments only")
        if self.ray is not None and self.over_services:
            raise ValueError("--ray runs in-process chains; --over-services runs them through sarl up on this host")
        if self.criterion is not None and self.name != "lifelong-family":
            raise ValueError("--criterion applies to the lifelong-family experiment only")
        if self.criterion is not None and not (0 < self.criterion <= 1 and self.check_every >= 1 and self.cap >= 1):
            raise ValueError(f"need 0 < --criterion <= 1, --check-every >= 1 and --cap >= 1, got {self.criterion}, "
                             f"{self.check_every}, {self.cap}")  # fmt: skip
        if self.criterion is not None and self.cap < self.check_every:
            raise ValueError(f"--cap ({self.cap}) is below --check-every ({self.check_every}): no check would "
                             "come after the first")  # fmt: skip
        if self.tasks is not None and self.tasks < 1:
            raise ValueError(f"--tasks must be >= 1, got {self.tasks}")
        if self.interim and (self.out is None or not self.out.is_dir()):
            raise ValueError("--interim needs --out, the directory of a run")
        if self.resume and not self.out:
            raise ValueError("--resume needs --out, the directory of the run to finish")
        if self.out is not None and self.out.exists() and not (self.resume or self.interim):
            raise ValueError(f"results directory {self.out} already exists: choose another --out, or add --resume")
        if self.resume and self.out is not None and not self.out.is_dir():
            raise ValueError(f"{self.out} holds no experiment to resume")

    def resume_command(self, base: Path) -> str:
        again = f"sarl experiment {self.name} --out {base} --resume" + (" --quick" if self.quick else "")
        again += f" --seeds {self.seeds}" if self.seeds else ""
        again += " --over-services" if self.over_services else ""
        again += (" --ray" + ("" if self.ray == "local" else f" {self.ray}")) if self.ray else ""
        if self.criterion:
            again += f" --criterion {self.criterion} --check-every {self.check_every} --cap {self.cap}"
        return again + (f" --tasks {self.tasks}" if self.tasks else "")


def _fail(message: str) -> int:
    print(f"sarl: {message}", file=sys.stderr)
    return 2


def launch(opts: ExperimentOptions) -> int:
    """Run the experiment(s); the exit status (0, also when drained; 2 for a refused request; 130 on Ctrl-C)."""
    from sarl.cluster import ClusterError, JobFailed
    from sarl.experiments.registry import registry
    from sarl.experiments.runner import Drained, ExperimentError, Profile, run

    if opts.interim:
        from sarl.experiments.interim import interim_table

        try:
            print(interim_table(opts.out))  # type: ignore[arg-type]
        except ExperimentError as exc:
            return _fail(str(exc))
        return 0
    base = opts.out or Path("experiments") / f"{opts.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    known, names = registry(), list(NAMES) if opts.name == "all" else [opts.name]
    t0 = time.perf_counter()
    for name in names:
        experiment = known[name]
        seeds = opts.seeds or (QUICK_SEEDS if opts.quick else experiment.default_seeds)
        out = base / name if opts.name == "all" else base
        # `all --resume` resumes what had started and starts the rest
        resume = opts.resume and (opts.name != "all" or (out / "experiment.json").exists())
        profile = Profile(seeds, opts.quick, opts.over_services, opts.tasks, opts.criterion, opts.check_every, opts.cap)
        try:
            figures = _with_progress(name, partial(run, experiment, profile, out, opts.workers, resume, ray=opts.ray))
        except (ExperimentError, ClusterError) as exc:
            return _fail(str(exc))
        except JobFailed as exc:
            print(f"sarl: {name}: {exc}", file=sys.stderr)
            return 1
        except Drained as exc:
            print(f"sarl: {exc}; every finished job is in {out}/jobs/. Resume with: {opts.resume_command(base)}",
                  file=sys.stderr)  # fmt: skip
            return 0
        except KeyboardInterrupt:
            print(f"sarl: {name} interrupted; every finished episode is in {out}/episodes.csv and every finished "
                  f"job in {out}/jobs/. Resume with: {opts.resume_command(base)}", file=sys.stderr)  # fmt: skip
            return 130
        print(f"{name}: {out}/report.md ({figures['seconds_this_run']:.0f} s)")
    if len(names) > 1:
        print(f"all experiments: {time.perf_counter() - t0:.0f} s")
    return 0


def _with_progress(name: str, body):
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    columns = (TextColumn(f"{name}"), BarColumn(), MofNCompleteColumn(), TextColumn("jobs"), TimeElapsedColumn())
    with Progress(*columns, transient=False) as progress:
        bar = progress.add_task(name, total=None)

        def update(done: int, total: int) -> None:
            progress.update(bar, completed=done, total=total)

        return body(update)
