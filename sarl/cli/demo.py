"""`sarl demo`: the main job (the whole system on a short lifelong run), or one scripted episode per task."""

from __future__ import annotations

import json
import sys
from pathlib import Path


def add_parsers(sub) -> None:
    from sarl.demo import DemoPlan
    from sarl.scripted import SEED

    plan = DemoPlan()
    p = sub.add_parser("demo", help="the main job: a lifelong PG-ELLA run of the whole system, results in runs/")
    p.add_argument(
        "--skid-episodes", type=int, default=plan.skid, help=f"training episodes on task 3 (default: {plan.skid})"
    )
    p.add_argument(
        "--evaluate",
        type=int,
        default=plan.evaluate,
        help=f"evaluation starts per task, at its start and end (default: {plan.evaluate})",
    )
    p.add_argument("--runs", default="runs", help="results directory (default: runs)")
    p.add_argument("--listen", help="router endpoints (default tcp/127.0.0.1:7447)")
    p.add_argument("--scripted", action="store_true", help="instead: one scripted episode per paper task")
    p.add_argument(
        "--view", action="store_true", help="serve the live view to a browser (the view extra; docs/view.md)"
    )
    p.add_argument(
        "--seed",
        type=int,
        help=f"the curricula's seed (default {plan.seed}); with --scripted, of the start/target draw ({SEED})",
    )
    p.add_argument("--basis", default="", help="the checkpoint directory the unseen family task starts from (default: "
                   "the expert basis, results/family-basis; sarl's learned one: results/learned-basis)")  # fmt: skip
    p.set_defaults(func=demo)


def demo(args, parser) -> int:
    if args.scripted:
        from sarl.scripted import SEED
        from sarl.tables import print_scripted

        print_scripted(SEED if args.seed is None else args.seed)
        return 0
    from deploy.secure import open_listen_warning
    from sarl.demo import DemoPlan, run_demo
    from services.options import endpoints

    listen = endpoints(args.listen)
    warning = open_listen_warning(listen or ())
    if warning:
        print(warning, file=sys.stderr, flush=True)
    plan = DemoPlan(evaluate=args.evaluate, skid=args.skid_episodes, basis=args.basis,
                    **({"seed": args.seed} if args.seed is not None else {}))  # fmt: skip
    from services.view.rerun_sink import ViewUnavailable

    try:
        out = run_demo(Path(args.runs), plan, listen, view=args.view)
    except ViewUnavailable as exc:
        print(f"sarl: {exc}", file=sys.stderr)
        return 2
    summary = json.loads((out / "summary.json").read_text())
    if summary["interrupted"]:
        return 130
    unseen = summary["unseen_task"]  # (None when the run left that part out)
    return 0 if summary["every_task_ends_at_90"] and (unseen is None or unseen["holds"]) else 1
