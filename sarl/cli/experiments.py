"""`sarl experiment`, `sarl compare`, `sarl replay` and `sarl basis`: a bad request is one line and exit status 2."""

from __future__ import annotations

import sys
from pathlib import Path

from services.options import add_options, from_namespace


def add_parsers(sub) -> None:
    from sarl.experiments import NAMES
    from sarl.experiments.launch import ExperimentOptions

    p = sub.add_parser(
        "experiment", help=f"run one of the paper's experiments or the lifelong study ({', '.join(NAMES)}, all)"
    )
    add_options(p, ExperimentOptions)
    p.set_defaults(func=experiment)

    p = sub.add_parser("compare", help="two lifelong runs side by side: do their success intervals overlap?")
    p.add_argument("run_a", help="a lifelong results directory (e.g. the in-process run)")
    p.add_argument("run_b", help="another of the same study (e.g. its --over-services run)")
    p.set_defaults(func=compare)

    p = sub.add_parser("replay", help="draw a recorded episode top-down (PNG) and render it (GIF)")
    p.add_argument("run_dir", help="a run directory with trajectories (sarl demo's runs/<time>, or an agent's)")
    p.add_argument("--episode", type=int, required=True, help="the episode number to draw")
    p.add_argument("--out", help="output directory (default: <run_dir>/replay)")
    p.add_argument("--robot", help="the robot whose episode it is (needed when several robots recorded it)")
    p.add_argument("--frames", type=int, default=40, help="GIF frames at most (default: %(default)s)")
    p.add_argument("--no-gif", action="store_true", help="only the top-down PNG")
    p.set_defaults(func=replay)

    p = sub.add_parser("basis", help="fit PG-ELLA to the family report's tuned tasks: the demo's expert basis")
    p.add_argument("--out", help="the checkpoint directory to write (default: the repository's results/family-basis)")
    p.add_argument("--k", type=int, default=3, help="columns of L (default: %(default)s)")
    p.add_argument("--episodes", type=int, default=3, help="rollouts of each θ*_t for its Γ_t (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="the rollouts' seed (default: %(default)s)")
    p.add_argument("--learned", nargs="?", const="", metavar="CHECKPOINT",
                   help="instead: the basis a lifelong chain learned (default: the criterion study's PG-ELLA on order "
                        "0) as a checkpoint directory (default --out: results/learned-basis), with its gate on the "
                        "demo's unseen task in gate.json")  # fmt: skip
    p.set_defaults(func=basis)


def _fail(message: str) -> int:
    print(f"sarl: {message}", file=sys.stderr)
    return 2


def experiment(args, parser) -> int:
    from sarl.experiments.launch import ExperimentOptions, launch

    try:
        options = from_namespace(ExperimentOptions, args)
    except ValueError as exc:
        return _fail(str(exc))
    return launch(options)


def compare(args, parser) -> int:
    from sarl.experiments.compare import CompareError, compare

    try:
        print(compare(Path(args.run_a), Path(args.run_b)), end="")
    except CompareError as exc:
        return _fail(str(exc))
    return 0


def replay(args, parser) -> int:
    from sarl.replay import ReplayError, replay

    try:
        written = replay(Path(args.run_dir), args.episode, Path(args.out) if args.out else None, args.frames,
                         gif=not args.no_gif, robot=args.robot)  # fmt: skip
    except ReplayError as exc:
        return _fail(str(exc))
    for path in written:
        print(path)
    return 0


def basis(args, parser) -> int:
    from sarl import expert_basis
    from sarl.experiments.runner import ExperimentError

    if args.learned is not None:
        return _learned_basis(args)
    if args.k < 1 or args.episodes < 1:
        return _fail(f"--k and --episodes must be >= 1, got {args.k} and {args.episodes}")
    try:
        learner = expert_basis.build(k=args.k, episodes=args.episodes, seed=args.seed)
    except ExperimentError as exc:
        return _fail(str(exc))
    out = expert_basis.write(Path(args.out) if args.out else expert_basis.EXPERT_BASIS, learner)
    print(f"{out}: PG-ELLA (k = {args.k}) fit to {learner.model.T} tasks of the family report")
    return 0


def _learned_basis(args) -> int:
    import json

    from sarl import expert_basis
    from sarl.demo import DemoPlan
    from sarl.demo_unseen import START_GAIN, UNSEEN_TASK

    chain = Path(args.learned) if args.learned else expert_basis.LEARNED_CHAIN
    try:
        learner = expert_basis.from_chain(chain)
    except (OSError, ValueError) as exc:
        return _fail(str(exc))
    out = expert_basis.write(Path(args.out) if args.out else expert_basis.LEARNED_BASIS, learner)
    plan = DemoPlan()
    shown = (
        chain.resolve().relative_to(expert_basis.RESULTS.parent)
        if chain.resolve().is_relative_to(expert_basis.RESULTS.parent)
        else chain
    )
    figures = {"chain": str(shown), **expert_basis.gate(learner, UNSEEN_TASK, plan.evaluate, plan.reward, START_GAIN)}
    (out / "gate.json").write_text(json.dumps(figures, indent=2) + "\n")
    verdict = "holds" if figures["holds"] else "misses"
    print(f"{out}: PG-ELLA learned online ({figures['tasks_in_basis']} tasks in L); on task {UNSEEN_TASK}, "
          f"{figures['starts']} starts: zero-shot start {figures['start']:.0%}, theta_u {figures['pi_u']:.0%}, mean "
          f"theta {figures['mean_theta']:.0%}: the demo's gate (30 points over both) {verdict}")  # fmt: skip
    return 0
