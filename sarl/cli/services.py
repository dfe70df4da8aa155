"""`sarl environment|world_control|agent|learner|teleop|ros2`: one service each, with the options its
`python -m services.<name>` takes (the same dataclass, services/<name>/main.py); and the running learner's
control commands, `sarl learner status|checkpoint|swap`."""

from __future__ import annotations

import importlib

from services.options import CONNECT_HELP, add_options, endpoints, from_namespace

#: The services, by command name: (module with `Options` and `run`, options class name, description).
SERVICES = {
    "environment": ("services.environment.main", "EnvironmentOptions", "the pybullet TurtleBot 2 of one robot"),
    "world_control": ("services.world_control.main", "WorldControlOptions", "serve and apply the task catalog"),
    "agent": ("services.agent.main", "AgentOptions", "run a curriculum on one robot"),
    "learner": ("services.learner.main", "LearnerOptions", "fit the active algorithm, publish policies"),
    "teleop": ("services.teleop.main", "TeleopOptions", "drive a robot from the keyboard"),
    "ros2": ("services.ros2.main", "Ros2Options", "mirror a robot into ROS 2 and take its cmd_vel back (ros2 extra)"),
}
NAMES = tuple(SERVICES)
CONTROL_HELP = {
    "status": "what the running learner holds and has consumed",
    "checkpoint": "write the learner's state now (--name N: into <checkpoint-dir>/named/N; else the directory itself)",
    "swap": "make ALGORITHM the active learner, between two trajectories",
}


def add_parsers(sub) -> None:
    from schemas.messages import ALGORITHM_NAMES

    for name, (module_name, options, description) in SERVICES.items():
        module = importlib.import_module(module_name)
        extra = "; sarl learner status|checkpoint|swap control a running one" if name == "learner" else ""
        p = sub.add_parser(name, help=f"run the {name} service{extra}", description=description,
                           epilog=getattr(module, "CONTROL", None))  # fmt: skip
        add_options(p, getattr(module, options))
        p.set_defaults(func=run_service, module=module_name, options=options, usage=p)
        if name == "learner":
            control = p.add_subparsers(dest="control", metavar="{status,checkpoint,swap}")
            for action, text in CONTROL_HELP.items():
                q = control.add_parser(action, prog=f"sarl learner {action}", help=text, description=text)
                if action == "swap":
                    q.add_argument("algorithm", choices=ALGORITHM_NAMES)
                if action == "checkpoint":
                    q.add_argument("--name", help="a name for this checkpoint (letters, digits, . _ -), not a path")
                q.add_argument("--connect", metavar="ENDPOINTS", help=CONNECT_HELP)
                q.add_argument("--timeout", type=float, default=10.0, help="s to wait for the answer (default: 10)")
                q.set_defaults(func=control_learner)


def run_service(args, parser) -> int:
    module = importlib.import_module(args.module)
    try:
        options = from_namespace(getattr(module, args.options), args)
    except ValueError as exc:  # the options' own checks: argparse's one-line usage error, exit status 2
        args.usage.error(str(exc))
    return module.run(options)


def control_learner(args, parser) -> int:
    from sarl.learner_control import control
    from schemas.messages import LearnerCommand

    command = LearnerCommand(command=args.control, algorithm=getattr(args, "algorithm", None) if args.control == "swap"
                             else None, path=getattr(args, "name", None))  # fmt: skip
    return control(command, endpoints(args.connect), args.timeout)
