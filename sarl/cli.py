"""The `sarl` command. Argument parsing only; each subcommand calls into a module."""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile


def _cmd_schema(args: argparse.Namespace) -> int:
    from schemas.keys import KEY_SPACE, markdown_table
    from schemas.messages import json_schemas

    if args.markdown:
        print(markdown_table())
        return 0
    doc = {
        "messages": json_schemas(),
        "keys": [
            {"key": k.display, "kind": k.kind, "request": k.request, "reply": k.reply, "description": k.description}
            for k in KEY_SPACE
        ],
    }
    if args.name:
        if args.name not in doc["messages"]:
            print(f"unknown message {args.name!r}; one of {', '.join(doc['messages'])}", file=sys.stderr)
            return 2
        doc = doc["messages"][args.name]
    print(json.dumps(doc, indent=2))
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    if args.scripted:
        return _cmd_demo_scripted(args)
    from pathlib import Path

    from deploy.secure import open_listen_warning
    from sarl.demo import DemoPlan, run_demo

    listen = tuple(args.listen.split(",")) if args.listen else None
    warning = open_listen_warning(listen or ())
    if warning:
        print(warning, file=sys.stderr, flush=True)
    plan = DemoPlan(
        evaluate=args.evaluate,
        seed=args.seed or 0,
        **({"skid": args.skid_episodes} if args.skid_episodes else {}),
    )
    out = run_demo(Path(args.runs), plan, listen)
    summary = json.loads((out / "summary.json").read_text())
    if summary["interrupted"]:
        return 130
    return 0 if summary["every_task_ends_at_90"] else 1


def _cmd_demo_scripted(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from sarl.scripted import run_scripted

    table = Table(title="One scripted episode per paper task (proportional controller, same start)")
    for col in ("task", "(μ1, μ2)", "steps", "driven m", "final d m", "final ω °", "reached", "return"):
        table.add_column(col, justify="right")
    for r in run_scripted(7 if args.seed is None else args.seed):
        table.add_row(
            str(r.task_index),
            f"({r.mu[0]:g}, {r.mu[1]:g})",
            str(r.steps),
            f"{r.distance_driven:.2f}",
            f"{r.final_d:.2f}",
            f"{r.final_omega_deg:+.1f}",
            "yes" if r.reached else "no",
            f"{r.total_reward:.1f}",
        )
    Console(width=120).print(table)
    return 0


def _cmd_tasks(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from services.environment.signature import motion_signature
    from services.world_control.tasks import TaskCatalog

    catalog = TaskCatalog(seed=args.seed, family=args.family)
    table = Table(title="Task catalog: motion signatures over 3 s (straight 1.5 m/s; arc 1.5 m/s, 1.5 rad/s; spin)")
    for col in ("task", "name", "straight m", "arc yaw °", "arc side-slip m/s", "spin yaw °"):
        table.add_column(col, justify="right")
    for index in range(1, args.count + 1):
        task = catalog.get(index)
        s = motion_signature(task)
        table.add_row(
            str(index),
            task.name,
            f"{s.straight_m:.2f}",
            f"{s.arc_yaw_deg:.0f}",
            f"{s.arc_side_slip:.2f}",
            f"{s.spin_yaw_deg:.0f}",
        )
    Console(width=120).print(table)
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    """Every benchmark's `run` returns a dict of figures; `--json` prints it, otherwise its `report`."""
    import importlib

    module = importlib.import_module(f"sarl.bench.{args.what}")
    if args.what == "env":
        figures = module.run(args.steps or 2000, args.rounds or 5)
    elif args.what == "transport":
        figures = module.run(args.steps or 100, args.rounds or 40)
    elif args.what == "flood":
        kinds = tuple(args.sections.split(",")) if args.sections else module.KINDS
        figures = module.run(kinds, per_s=args.rate, steps=args.steps or 1000, rounds=args.rounds or 6)
    elif args.what == "ppo":
        figures = module.run(count=args.count or 200_000, seeds=args.seeds or 1)
    elif args.what == "fuzz":
        figures = module.run(count=args.count or 40_000)
    elif args.what == "learn":
        sections = tuple(args.sections.split(",")) if args.sections else module.SECTIONS
        figures = module.run(sections, seeds=args.seeds or 5, workers=args.workers)
    else:
        figures = module.run(count=args.count or 2000)
    print(json.dumps(figures, indent=2, default=str) if args.json else module.report(figures))
    return 0


CONTROL_ACTIONS = ("status", "checkpoint", "swap")
CONTROL_HELP = {
    "status": "what the running learner holds and has consumed",
    "checkpoint": "write the learner's state now (--name N: into <checkpoint-dir>/named/N; else the directory itself)",
    "swap": "make ALGORITHM the active learner, between two trajectories",
}

SERVICES = {
    "environment": "services.environment.service",
    "world_control": "services.world_control.service",
    "agent": "services.agent.service",
    "learner": "services.learner.service",
    "teleop": "services.teleop.service",
}


def _cmd_certs(args: argparse.Namespace) -> int:
    from pathlib import Path

    from deploy.certs import CertsError, make_material
    from deploy.secure import default_secrets_dir, identities
    from schemas.topology import load_topology

    out = Path(args.dir).expanduser() if args.dir else default_secrets_dir()
    try:
        written = make_material(out, identities(load_topology()), args.host or (), args.days)
    except CertsError as exc:
        print(f"sarl: {exc}", file=sys.stderr)
        return 2
    print(f"secrets in {out} (keep them there; copy ca.pem and one credentials/<identity> to each other host):")
    for path in written:
        print(f"  {path}")
    return 0


def _cmd_up(args: argparse.Namespace) -> int:
    from deploy.secure import SecureError, load_profile, open_listen_warning
    from deploy.supervisor import StartInterrupted, Supervisor, SupervisorError

    listen = tuple(args.listen.split(",")) if args.listen else None
    secure = None
    if args.secure:
        try:
            secure = load_profile(args.secrets, listen)
        except SecureError as exc:
            print(f"sarl: {exc}", file=sys.stderr)
            return 2
    elif args.secrets:
        print("sarl: --secrets needs --secure", file=sys.stderr)
        return 2
    else:
        warning = open_listen_warning(listen or ())
        if warning:
            print(warning, file=sys.stderr, flush=True)
    if args.curriculum or args.demos:  # a bad file fails here, in one line, not in every restarted agent
        from services.agent.service import load_curriculum, load_user

        load_curriculum(args.curriculum, None, None)
        load_user(args.demos)
    agent, learner = ["--wait"], ["--algorithm", args.algorithm]
    if args.episodes:
        agent += ["--episodes", str(args.episodes)]
    if args.curriculum:
        agent += ["--curriculum", args.curriculum]
    if args.demos:
        agent += ["--demos", args.demos]
    if args.sync:
        agent += ["--sync"]
    # a restarted agent resumes its run and a restarted learner its state, journal replayed
    # (docs/reliability.md); by default for this supervisor's lifetime
    state_dir = args.state_dir or tempfile.mkdtemp(prefix="sarl-state-")
    agent += ["--state-dir", state_dir]
    learner += ["--checkpoint-dir", args.checkpoint_dir or os.path.join(state_dir, "learner")]
    environment = ["--reward", args.reward] + (["--mode", "realtime"] if args.teleop else [])
    extra = {"agent": agent, "learner": learner, "environment": environment}
    skip = (("learner",) if args.no_learner else ()) + (("agent",) if args.teleop else ())
    try:
        sup = Supervisor(
            robots=tuple(args.robots.split(",")),
            listen=listen,
            skip=skip,
            extra_args=extra,
            link=args.link,
            pace=args.pace,
            secure=secure,
        )
    except SecureError as exc:  # a secret missing for one of the services
        print(f"sarl: {exc}", file=sys.stderr)
        return 2
    sup.install_signal_handlers()
    try:
        sup.start()
    except SupervisorError as exc:
        sup.say("supervisor", f"{'' if isinstance(exc, StartInterrupted) else 'ERROR: '}{exc}")
        sup.stop()
        return 130 if isinstance(exc, StartInterrupted) else 1
    return sup.run()


def _cmd_router(args: argparse.Namespace) -> int:
    """A router on `--listen` until SIGINT or SIGTERM (exit 0)."""
    import signal
    import threading

    from services.session import SessionConfig, open_session

    listen = tuple(e.strip() for e in args.listen.split(",") if e.strip())
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    session = open_session(SessionConfig(mode="router", connect=(), listen=listen))
    print(f"sarl router: listening on {', '.join(listen)}; Ctrl-C stops it", flush=True)
    try:
        while not stop.wait(0.5):
            pass
    finally:
        session.close()
    return 0


def _cmd_learner_control(args: argparse.Namespace) -> int:
    from schemas import keys
    from schemas.messages import LearnerCommand, LearnerStatus
    from services.queries import QueryError
    from services.runtime import ServiceRuntime
    from services.session import SessionConfig

    cmd = LearnerCommand(
        command=args.action,
        algorithm=getattr(args, "algorithm", None),
        path=getattr(args, "name", None),
    )
    cfg = SessionConfig.from_env(connect=tuple(args.connect.split(",")) if args.connect else None)
    with ServiceRuntime("operator", "0", cfg, handle_signals=False) as rt:
        try:
            status = rt.query(keys.LEARNER_CONTROL, cmd, LearnerStatus, timeout=args.timeout)
        except QueryError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
    print(status.model_dump_json(indent=2))
    return 0


def _cmd_status(args: argparse.Namespace) -> int:
    from sarl.status import main

    return main(tuple(args.connect.split(",")) if args.connect else None, args.timeout)


def build_parser() -> argparse.ArgumentParser:
    from schemas.messages import ALGORITHM_NAMES
    from services.environment.config import REWARD_OPTIONS

    parser = argparse.ArgumentParser(
        prog="sarl", description="Search-and-rescue lifelong RL on a simulated TurtleBot 2"
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("schema", help="print the JSON Schema of every wire message and the key space")
    p.add_argument("name", nargs="?", help="only this message")
    p.add_argument("--markdown", action="store_true", help="instead: the key table as markdown (as in the README)")
    p.set_defaults(func=_cmd_schema)

    p = sub.add_parser("demo", help="the main job: a lifelong PG-ELLA run of the whole system, results in runs/")
    p.add_argument("--skid-episodes", type=int, help="training episodes on task 3 (default: sarl/demo.py DemoPlan)")
    p.add_argument("--evaluate", type=int, default=50, help="evaluation starts per task, at its start and end")
    p.add_argument("--runs", default="runs", help="results directory")
    p.add_argument("--listen", help="router endpoints (default tcp/127.0.0.1:7447)")
    p.add_argument("--scripted", action="store_true", help="instead: one scripted episode per paper task")
    p.add_argument(
        "--seed", type=int, help="the curricula's seed (default 0); with --scripted, of the start/target draw (7)"
    )
    p.set_defaults(func=_cmd_demo)

    p = sub.add_parser("tasks", help="print the task catalog with each task's measured motion signature")
    p.add_argument("--count", type=int, default=8, help="tasks to list (1-5 are the paper's)")
    p.add_argument("--seed", type=int, default=0, help="seed of the sampled family")
    p.add_argument("--family", default="skid", choices=("skid", "broad"), help="sampled family (tasks.py)")
    p.set_defaults(func=_cmd_tasks)

    for name in SERVICES:  # listed for --help; `main` hands their arguments to the service itself
        extra = "; sarl learner status|checkpoint|swap ALGORITHM control a running one" if name == "learner" else ""
        sub.add_parser(name, help=f"run the {name} service (sarl {name} --help){extra}", add_help=False)

    p = sub.add_parser("router", help="a bare zenoh router, for setups without the supervisor")
    p.add_argument("--listen", default="tcp/127.0.0.1:7447", help="endpoints, comma-separated")
    p.set_defaults(func=_cmd_router)

    p = sub.add_parser("status", help="the live services, their restarts, drops by cause and counters")
    p.add_argument("--connect", help="router endpoint(s), comma-separated (default tcp/127.0.0.1:7447)")
    p.add_argument("--timeout", type=float, default=0.8, help="s to wait for the services' answers")
    p.set_defaults(func=_cmd_status)

    p = sub.add_parser("up", help="the supervisor: router plus every service, until stopped")
    p.add_argument("--robots", default="tb0", help="comma-separated robot ids (one environment+agent each)")
    p.add_argument("--no-learner", action="store_true", help="leave the learner to another host")
    p.add_argument(
        "--teleop",
        action="store_true",
        help="the recording profile: environments in real time, no agents; drive with `sarl teleop [--record F]`",
    )
    p.add_argument("--listen", help="router endpoints, comma-separated (default tcp/127.0.0.1:7447)")
    p.add_argument("--episodes", type=int, help="episodes per task of the agent's default curriculum")
    p.add_argument(
        "--state-dir",
        help="where the agents keep their progress and outboxes, and the learner its checkpoint unless "
        "--checkpoint-dir says otherwise, to resume after a restart (default: a new temporary directory, so "
        "a new sarl up starts a new run)",
    )
    p.add_argument("--curriculum", help="curriculum JSON for the agents (see services/agent/curriculum.py)")
    p.add_argument("--algorithm", default="pg-ella", choices=ALGORITHM_NAMES, help="the learner's starting algorithm")
    p.add_argument(
        "--link",
        default="peer",
        choices=("peer", "router"),
        help="agent-environment traffic: a direct peer link per robot (default) or through the router",
    )
    p.add_argument(
        "--pace",
        choices=("hot", "economical"),
        help="how agents and environments wait in lockstep (default: hot for one pair per two cores)",
    )
    p.add_argument("--demos", help="demonstration file (sarl teleop --record) for the user policies")
    p.add_argument(
        "--sync",
        action="store_true",
        help="agents in synchronous mode: each episode waits for the policy after every update before it "
        "(reproducible; docs/reliability.md)",
    )
    p.add_argument(
        "--reward",
        default="paper",
        choices=REWARD_OPTIONS,
        help="the environments' continuous-mode reward option (docs/learning.md); paper by default",
    )
    p.add_argument("--checkpoint-dir", help="where the learner checkpoints and journals (default: STATE_DIR/learner)")
    p.add_argument(
        "--secure",
        action="store_true",
        help="the secure profile: TLS, a user and password per service, access control from the topology "
        "(deploy/secure/profile.toml; make the secrets first with `sarl certs`)",
    )
    p.add_argument(
        "--secrets", help="the secrets directory `sarl certs` wrote (default: the profile's, ~/.sarl/secure)"
    )
    p.set_defaults(func=_cmd_up)

    p = sub.add_parser("certs", help="make the secure profile's throw-away CA, router certificate and passwords")
    p.add_argument("dir", nargs="?", help="a new directory for them (default ~/.sarl/secure)")
    p.add_argument(
        "--host",
        action="append",
        help="a name or address the router is reached by from other hosts (repeat; localhost is always in)",
    )
    p.add_argument("--days", type=int, default=90, help="validity of the certificates (default 90)")
    p.set_defaults(func=_cmd_certs)

    # `sarl learner status|checkpoint|swap` (main() routes them here); not listed under its own name
    lp = sub.add_parser("learner-control", prog="sarl learner")
    lsub = lp.add_subparsers(dest="action", required=True)
    for action in CONTROL_ACTIONS:
        q = lsub.add_parser(action, prog=f"sarl learner {action}", help=CONTROL_HELP[action])
        if action == "swap":
            q.add_argument("algorithm", choices=ALGORITHM_NAMES)
        if action == "checkpoint":
            q.add_argument("--name", help="a name for this checkpoint (letters, digits, . _ -), not a path")
        q.add_argument("--connect", help="zenoh endpoint(s), comma-separated")
        q.add_argument("--timeout", type=float, default=10.0)
        q.set_defaults(func=_cmd_learner_control)

    from sarl.experiments.cli import add_parsers

    add_parsers(sub)

    p = sub.add_parser("bench", help="benchmarks (not tests)")
    benches = ["env", "flood", "fuzz", "learn", "learner", "ppo", "transport"]
    p.add_argument("what", choices=benches, help="which benchmark")
    p.add_argument("--json", action="store_true", help="print one JSON object with every figure")
    p.add_argument("--steps", type=int, help="control steps per measurement (env 2000, transport 100 per block)")
    p.add_argument("--rounds", type=int, help="interleaved rounds (env 5, transport 40)")
    p.add_argument(
        "--count",
        type=int,
        help="learner: trajectories replayed per algorithm (2,000); fuzz: payloads (40,000); ppo: env steps (200,000)",
    )
    p.add_argument(
        "--sections",
        help="learn: comma-separated, of pg, stretch, headroom, q, pg-ella; flood: of stale, twist, oversized "
        "(default all)",
    )
    p.add_argument("--rate", type=float, default=5000.0, help="flood: messages per second (oversized: 20)")
    p.add_argument("--seeds", type=int, help="learn: seeds per learning figure (5); ppo: seeds (1)")
    p.add_argument("--workers", type=int, help="learn: worker processes (default: one per core)")
    p.set_defaults(func=_cmd_bench)
    return parser


def main(argv: list[str] | None = None) -> int:
    from services.runtime import run_command

    argv = list(sys.argv[1:] if argv is None else argv)
    if len(argv) >= 2 and argv[0] == "learner" and argv[1] in CONTROL_ACTIONS:
        argv = ["learner-control", *argv[1:]]  # `sarl learner swap pg-ella` is a control query
    elif argv and argv[0] in SERVICES:  # a service parses its own arguments
        service_main = __import__(SERVICES[argv[0]], fromlist=["main"]).main
        return run_command(lambda: service_main(argv[1:]), f"sarl {argv[0]}")
    args = build_parser().parse_args(argv)
    return run_command(lambda: args.func(args), "sarl")


if __name__ == "__main__":
    sys.exit(main())
