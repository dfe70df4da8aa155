"""`sarl experiment` and `sarl replay`: argument parsing and the user-facing errors (one line, exit 2)."""

from __future__ import annotations

import argparse
import sys
import time
from functools import partial
from pathlib import Path


def add_parsers(sub) -> None:
    from sarl.experiments import NAMES

    names = ", ".join(NAMES)
    p = sub.add_parser("experiment", help=f"run one of the paper's experiments or the lifelong study ({names}, all)")
    p.add_argument("name", help=f"one of {names}, or all")
    p.add_argument("--seeds", type=int, help="independent repetitions (default: the experiment's; 2 with --quick)")
    p.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    p.add_argument("--quick", action="store_true", help="the small profile (under 2 minutes each; CI runs it)")
    p.add_argument("--out", help="results directory (default experiments/<name>-<time>; must not exist)")
    p.add_argument("--resume", action="store_true", help="finish an interrupted run in --out")
    p.add_argument(
        "--over-services",
        action="store_true",
        help="lifelong: run every chain through sarl up (router, services, one agent) instead of in process",
    )
    p.add_argument(
        "--tasks",
        type=int,
        help="lifelong: only the first N tasks of each seed's order (a shorter study; the default is all 35)",
    )
    p.set_defaults(func=cmd_experiment)

    p = sub.add_parser("compare", help="two lifelong runs side by side: do their success intervals overlap?")
    p.add_argument("run_a", help="a lifelong results directory (e.g. the in-process run)")
    p.add_argument("run_b", help="another of the same study (e.g. its --over-services run)")
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("replay", help="draw a recorded episode top-down (PNG) and render it (GIF)")
    p.add_argument("run_dir", help="a run directory with trajectories (sarl demo's runs/<time>, or an agent's)")
    p.add_argument("--episode", type=int, required=True, help="the episode number to draw")
    p.add_argument("--out", help="output directory (default: <run_dir>/replay)")
    p.add_argument("--robot", help="the robot whose episode it is (needed when several robots recorded it)")
    p.add_argument("--frames", type=int, default=40, help="GIF frames at most (default 40)")
    p.add_argument("--no-gif", action="store_true", help="only the top-down PNG")
    p.set_defaults(func=cmd_replay)


def _fail(message: str) -> int:
    print(f"sarl: {message}", file=sys.stderr)
    return 2


def cmd_experiment(args: argparse.Namespace) -> int:
    from sarl.experiments import NAMES

    # every check that needs no simulator comes before the experiments (and pybullet) are imported
    if args.name != "all" and args.name not in NAMES:
        return _fail(f"unknown experiment {args.name!r}; choose from {', '.join(NAMES)}, or all")
    if args.seeds is not None and args.seeds < 1:
        return _fail(f"--seeds must be >= 1, got {args.seeds}")
    if args.workers < 1:
        return _fail(f"--workers must be >= 1, got {args.workers}")
    if args.over_services and args.name != "lifelong":
        return _fail("--over-services applies to the lifelong experiment only")
    if args.tasks is not None and args.name != "lifelong":
        return _fail("--tasks applies to the lifelong experiment only")
    if args.tasks is not None and args.tasks < 1:
        return _fail(f"--tasks must be >= 1, got {args.tasks}")
    if args.resume and not args.out:
        return _fail("--resume needs --out, the directory of the run to finish")
    stamp = time.strftime("%Y%m%d-%H%M%S")
    base = Path(args.out) if args.out else Path("experiments") / f"{args.name}-{stamp}"
    if base.exists() and not args.resume:
        return _fail(f"results directory {base} already exists: choose another --out, or add --resume")
    if args.resume and not base.is_dir():
        return _fail(f"{base} holds no experiment to resume")

    from sarl.experiments.registry import registry
    from sarl.experiments.runner import ExperimentError, Profile, run

    known = registry()
    names = list(NAMES) if args.name == "all" else [args.name]
    t0 = time.perf_counter()
    for name in names:
        experiment = known[name]
        seeds = args.seeds or (2 if args.quick else experiment.default_seeds)
        out = base / name if args.name == "all" else base
        # `all --resume` resumes what had started and starts the rest
        resume = args.resume and (args.name != "all" or (out / "experiment.json").exists())
        profile = Profile(seeds, args.quick, args.over_services, args.tasks)
        try:
            figures = _with_progress(name, partial(run, experiment, profile, out, args.workers, resume))
        except ExperimentError as exc:
            return _fail(str(exc))
        except KeyboardInterrupt:
            again = f"sarl experiment {args.name} --out {base} --resume" + (" --quick" if args.quick else "")
            again += f" --seeds {args.seeds}" if args.seeds else ""
            again += " --over-services" if args.over_services else ""
            again += f" --tasks {args.tasks}" if args.tasks else ""
            print(
                f"sarl: {name} interrupted; every finished episode is in {out}/episodes.csv and every finished "
                f"job in {out}/jobs/. Resume with: {again}",
                file=sys.stderr,
            )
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


def cmd_compare(args: argparse.Namespace) -> int:
    from sarl.experiments.compare import CompareError, compare

    try:
        print(compare(Path(args.run_a), Path(args.run_b)), end="")
    except CompareError as exc:
        return _fail(str(exc))
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    from sarl.replay import ReplayError, replay

    try:
        written = replay(
            Path(args.run_dir),
            args.episode,
            Path(args.out) if args.out else None,
            args.frames,
            gif=not args.no_gif,
            robot=args.robot,
        )
    except ReplayError as exc:
        return _fail(str(exc))
    for path in written:
        print(path)
    return 0
