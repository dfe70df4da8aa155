"""`sarl bench NAME`: the benchmarks (not tests). Each has its options in `sarl/bench/options.py` (flags
and defaults, light to import), a module `sarl/bench/NAME.py` (`-` as `_`) with `run(**options)` returning a dict of
figures and `report(figures)`; `--json` prints the figures instead of the report."""

from __future__ import annotations

import importlib
import json
import sys

from services.options import add_options, from_namespace

SUMMARIES = {
    "chaos": "random overlapping faults through a two-robot run, then nothing lost and the same final state",
    "cluster": "episodes per second on Ray, one node and two, beside the local pool (needs the cluster extra)",
    "env": "control steps per second of the environment core, beside bare pybullet",
    "flood": "what a flooding client does to the environment's two loops",
    "fuzz": "every service's memory under a long stream of hostile payloads",
    "learning": "the learners in process, each figure on held-out evaluation starts beside the baselines",
    "learner-load": "trajectories per second a learner service takes, beside its core alone",
    "ppo": "Stable-Baselines3's PPO on the Gymnasium environment (needs the rl extra)",
    "record": "the wire codec and a ROS 2 recording, per control step, in one process",
    "ros2": "the ROS 2 backend's steps/s beside pybullet's, the bridge's latency, a stalled subscriber (ros2 extra)",
    "transport": "the lockstep loop over zenoh beside the in-process loop",
}


def add_parsers(sub) -> None:
    from sarl.bench.options import OPTIONS

    p = sub.add_parser("bench", help="benchmarks (not tests): " + ", ".join(OPTIONS))
    benches = p.add_subparsers(dest="bench", required=True, metavar="BENCH")
    for name, options in OPTIONS.items():
        q = benches.add_parser(name, help=SUMMARIES[name], description=f"sarl bench {name}: {SUMMARIES[name]}")
        add_options(q, options)
        q.add_argument("--json", action="store_true", help="print one JSON object with every figure")
        q.set_defaults(func=bench, options=options, usage=q)


def bench(args, parser) -> int:
    from sarl.bench.options import arguments

    try:
        options = from_namespace(args.options, args)
    except ValueError as exc:
        args.usage.error(str(exc))
    module = importlib.import_module(f"sarl.bench.{args.bench.replace('-', '_')}")
    try:
        figures = module.run(**arguments(options))
    except ValueError as exc:  # a bad input file the bench reads (a chaos schedule)
        print(f"sarl: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(figures, indent=2, default=str) if args.json else module.report(figures))
    return 1 if figures.get("holds") is False else 0  # a bench with pass/fail checks (chaos) fails the command
