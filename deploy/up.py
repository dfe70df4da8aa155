"""`sarl up`: the whole system on this host under the supervisor, from one set of options.

The services' own options are built here as their option dataclasses (services/*/main.py) and handed to
the supervisor as the flags that differ from those services' defaults (`services.options.to_argv`), so a
default lives in one place. A curriculum or demonstration file is read once here first: a bad one fails
in one line before anything starts, not in every restarted agent.

State: a restarted agent resumes its run and a restarted learner its state, journal replayed
(docs/reliability.md); by default for this supervisor's lifetime (a new temporary directory), with
`--state-dir` across runs of `sarl up`.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

from deploy.secure import SecureError, SecureProfile, load_profile, open_listen_warning
from deploy.supervisor import StartInterrupted, Supervisor, SupervisorError
from schemas.messages import ALGORITHM_NAMES
from schemas.topology import default_topology
from services.agent.curriculum import load_curriculum, load_user_policies
from services.agent.main import AgentOptions
from services.environment.config import REWARD_OPTIONS
from services.environment.main import EnvironmentOptions
from services.learner.main import LearnerOptions
from services.options import ConfigError, endpoints, option, to_argv
from services.world_control.main import WorldControlOptions
from services.world_control.tasks import ALL_FAMILIES, DEFAULT_FAMILY


@dataclass(frozen=True)
class UpOptions:
    robots: str | None = option(
        None, "comma-separated robot ids, one environment and one agent each (default: the topology's fleet)"
    )
    no_learner: bool = option(False, "leave the learner to another host")
    teleop: bool = option(
        False, "the recording profile: environments in real time, no agents; drive with `sarl teleop [--record F]`"
    )
    listen: str | None = option(None, "router endpoints, comma-separated (default tcp/127.0.0.1:7447)")
    episodes: int | None = option(None, "episodes per task of the agents' default curriculum (default: the agent's)")
    state_dir: Path | None = option(
        None,
        "where the agents keep their progress and outboxes, and the learner its checkpoint unless "
        "--checkpoint-dir says otherwise, to resume after a restart (default: a new temporary directory, so a "
        "new sarl up starts a new run)",
    )
    curriculum: Path | None = option(None, "curriculum JSON for the agents (see services/agent/curriculum.py)")
    algorithm: str = option(LearnerOptions.algorithm, "the learner's starting algorithm", choices=ALGORITHM_NAMES)
    link: str = option(
        "peer",
        "agent-environment traffic: a direct peer link per robot, or through the router",
        choices=("peer", "router"),
    )
    pace: str | None = option(
        None,
        "how agents and environments wait in lockstep (default: hot for one pair per two cores)",
        choices=("hot", "economical"),
    )
    demos: Path | None = option(
        None,
        "demonstrations for the user policies: a file of `sarl teleop --record`, or an MCAP recording of "
        "teleop (sarl's own or a ROS 2 robot's cmd_vel + odom; docs/recordings.md)",
    )
    demos_target: str | None = option(
        None, "X,Y: the target's position, m, for --demos FILE.mcap from a robot that did not record it"
    )
    sync: bool = option(
        False,
        "agents in synchronous mode: each episode waits for the policy after every update before it "
        "(reproducible; docs/reliability.md)",
    )
    reward: str = option(
        EnvironmentOptions.reward, "the environments' continuous-mode reward (docs/learning.md)", choices=REWARD_OPTIONS
    )
    checkpoint_dir: Path | None = option(
        None, "where the learner checkpoints and journals (default: STATE_DIR/learner)"
    )
    secure: bool = option(
        False,
        "the secure profile: TLS, a user and password per service, access control from the topology "
        "(deploy/secure/profile.toml; make the secrets first with `sarl certs`)",
    )
    secrets: Path | None = option(None, "the secrets directory `sarl certs` wrote (default: ~/.sarl/secure)")
    record: Path | None = option(None, "record the run to this .mcap file, ROS 2 messages (docs/recordings.md)")
    backend: str = option("pybullet", "the robots: sarl's pybullet TurtleBots, or ROS 2 robots (or simulators) "
                          "through their own cmd_vel and odom (the ros2 extra; docs/ros2.md)",
                          choices=("pybullet", "ros2"))  # fmt: skip
    ros2: bool = option(
        False, "mirror each robot into ROS 2 (/R/odom, /R/pose, ...) and take /R/cmd_vel back, with /clock from "
        "the first robot's simulation clock in lockstep runs (the ros2 extra; docs/ros2.md)"
    )  # fmt: skip
    view: bool = option(False, "serve the live view: rerun's web viewer and relay (the view extra; docs/view.md)")
    view_rrd: Path | None = option(None, "write the live view to this .rrd file too (`rerun FILE` replays it)")
    view_port: int | None = option(None, "the web viewer's port for --view (default: a free one)")
    family: str = option(
        DEFAULT_FAMILY,
        "the task family of task indices 6 and up (rescue: every task factor, docs/family.md)",
        choices=ALL_FAMILIES,
    )
    tasks_file: Path | None = option(
        None, "JSON list of TaskSpecs, each with its index, that world_control serves in place of the catalog's"
    )

    def __post_init__(self) -> None:
        self.robot_ids()  # ValueError naming a robot id outside the topology's pattern
        if self.secrets is not None and not self.secure:
            raise ValueError("--secrets needs --secure")
        if self.ros2:
            from services.ros2.main import MISSING, ros2_available
            from services.ros2.names import RosNameError, namespaces

            if not ros2_available():
                raise ValueError(f"--ros2: {MISSING}")
            try:
                namespaces(self.robot_ids())
            except RosNameError as exc:
                raise ValueError(f"--ros2: {exc}") from None
        if (self.view_rrd is not None or self.view_port is not None) and not self.view:
            raise ValueError("--view-rrd and --view-port need --view")
        if self.demos_target is not None:
            if self.demos is None or self.demos.suffix != ".mcap":
                raise ValueError("--demos-target needs --demos FILE.mcap")
            self.target()

    def robot_ids(self) -> tuple[str, ...]:
        """--robots, or the topology's fleet; ValueError naming an id the topology's pattern refuses."""
        topology = default_topology()
        if self.robots is None:
            return topology.robots
        try:
            return topology.check_robots([r.strip() for r in self.robots.split(",") if r.strip()])
        except ValueError as exc:
            raise ValueError(f"--robots: {exc}") from None

    def target(self) -> tuple[float, float] | None:
        """--demos-target as (x, y) m; ValueError naming it when it is not two finite numbers."""
        if self.demos_target is None:
            return None
        try:
            x, y = (float(v) for v in self.demos_target.split(","))
        except ValueError:
            raise ValueError(f"--demos-target: expected X,Y in m, got {self.demos_target!r}") from None
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError(f"--demos-target: expected finite X,Y in m, got {self.demos_target!r}")
        return x, y


def agent_demos(opts: UpOptions, state_dir: Path) -> Path | None:
    """--demos as the agents read it: an MCAP recording becomes a demonstration file in the state directory
    (once, here); ConfigError naming the file and what is missing."""
    if opts.demos is None or opts.demos.suffix != ".mcap":
        return opts.demos
    from schemas.codec import encode_many
    from services.recording.demonstrations import demonstrations_from_mcap
    from services.recording.mcap_file import RecordingError

    try:
        demos = demonstrations_from_mcap(opts.demos, opts.target())
    except (RecordingError, OSError) as exc:
        raise ConfigError(f"bad demonstrations: {exc}") from None
    out = state_dir / "demonstrations.msgpack"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(encode_many(demos))
    return out


def service_arguments(opts: UpOptions, state_dir: Path) -> dict[str, list[str]]:
    """The flags each service gets beyond the topology's command, by service name."""
    agent = AgentOptions(
        wait=True,
        curriculum=opts.curriculum,
        demos=opts.demos,
        sync=opts.sync,
        state_dir=state_dir,
        **({"episodes": opts.episodes} if opts.episodes is not None else {}),
    )
    learner = LearnerOptions(algorithm=opts.algorithm, checkpoint_dir=opts.checkpoint_dir or state_dir / "learner")
    environment = EnvironmentOptions(reward=opts.reward, mode="realtime" if opts.teleop else "lockstep",
                                     backend=opts.backend)  # fmt: skip
    world = WorldControlOptions(family=opts.family, tasks_file=opts.tasks_file)  # a bad tasks file fails here
    out = {"agent": to_argv(agent), "learner": to_argv(learner), "environment": to_argv(environment),
           "world_control": to_argv(world)}  # fmt: skip
    if opts.ros2 and not opts.teleop:  # /clock: the first robot's simulation clock (docs/ros2.md, "Clock")
        out[f"ros2_bridge/{opts.robot_ids()[0]}"] = ["--clock"]
    return out


def supervisor(opts: UpOptions) -> Supervisor:
    """The supervisor `opts` asks for; SecureError or ConfigError (from the files) naming what is wrong."""
    listen = endpoints(opts.listen)
    secure: SecureProfile | None = load_profile(opts.secrets, listen) if opts.secure else None
    if secure is None:
        warning = open_listen_warning(listen or ())
        if warning:
            print(warning, file=sys.stderr, flush=True)
    load_curriculum(opts.curriculum)  # a bad file fails here, in one line, not in every restarted agent
    state_dir = opts.state_dir or Path(tempfile.mkdtemp(prefix="sarl-state-"))
    opts = dataclasses.replace(opts, demos=agent_demos(opts, state_dir), demos_target=None)
    load_user_policies(opts.demos)
    skip = (("learner",) if opts.no_learner else ()) + (("agent",) if opts.teleop else ())
    return Supervisor(
        robots=opts.robot_ids(),
        listen=listen,
        skip=skip,
        extra_args=service_arguments(opts, state_dir),
        link=opts.link,
        pace=opts.pace,
        secure=secure,
        enable=("ros2_bridge",) if opts.ros2 else (),
    )


def view_process(opts: UpOptions):
    """`--view`: the live view as a low-priority child serving the web viewer (and writing --view-rrd), or
    None. ViewUnavailable without the extra."""
    if not opts.view:
        return None
    from services.view.process import ViewProcess

    return ViewProcess(opts.view_rrd, web=True, web_port=opts.view_port or 0)


def view_env(sup: Supervisor) -> dict[str, str]:
    """What the view's session needs: nothing, or under the secure profile the `viewer` identity, which
    may subscribe and nothing else (docs/view.md)."""
    return sup.secure.service_env("viewer") if sup.secure is not None else {}


def up(opts: UpOptions) -> int:
    """Run the system until stopped; the exit status (2 a bad secure profile, 1 a failed start, 130 a stop
    during the start)."""
    try:
        sup = supervisor(opts)
    except SecureError as exc:
        print(f"sarl: {exc}", file=sys.stderr)
        return 2
    recording = None
    if opts.record is not None:
        from services.recording.mcap_file import RecordingError
        from services.recording.recorder import BackgroundRecording

        try:
            recording = BackgroundRecording(opts.record)
        except RecordingError as exc:
            print(f"sarl: {exc}", file=sys.stderr)
            return 2
    try:
        if opts.view and sup.secure is not None:
            sup.secure.credentials("viewer")  # SecureError naming the file when the view has no identity
        view = view_process(opts)
    except RuntimeError as exc:  # SecureError; ViewUnavailable: the extra missing, a port taken
        print(f"sarl: {exc}", file=sys.stderr)
        return 2

    def on_router(session) -> None:  # before any service: the recorder and the view miss nothing
        if recording is not None:
            recording.attach(session)
        if view is not None:
            sup.say("supervisor", view.start(sup.connect_endpoint(), view_env(sup)))

    sup.install_signal_handlers()
    try:
        try:
            sup.start(on_router=on_router)
        except SupervisorError as exc:
            interrupted = isinstance(exc, StartInterrupted)
            sup.say("supervisor", f"{'' if interrupted else 'ERROR: '}{exc}")
            sup.stop()
            return 130 if interrupted else 1
        return sup.run()
    finally:
        if recording is not None and (summary := recording.finish()) is not None:
            sup.say("supervisor", summary.text())
        if view is not None and (drawn := view.finish()) is not None:
            sup.say("supervisor", drawn)
