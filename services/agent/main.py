"""`sarl agent` / `python -m services.agent`: the agent's options and start-up (parse, open the runtime,
build the shell, run the curriculum)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from schemas.keys import DEFAULT_ROBOT
from services.agent.curriculum import DEFAULT_EPISODES, DEFAULT_USER_EPISODES, load_curriculum, load_user_policies
from services.agent.outbox import Outbox
from services.agent.progress import ProgressFile
from services.agent.service import SERVICE, AgentService
from services.agent.trajectory_recorder import TrajectoryRecorder
from services.inbox import PACES, RECEIVE_MODES, Inbox
from services.options import connect_option, endpoints, option, parse_options
from services.runtime import ServiceRuntime, setup_logging
from services.session import LINKS, SessionConfig, peer_socket, with_peer_link


@dataclass(frozen=True)
class AgentOptions:
    robot: str = option(DEFAULT_ROBOT, "the robot's id (its keys are sarl/<robot>/...)")
    connect: str | None = connect_option()
    curriculum: Path | None = option(
        None, "curriculum JSON (services/agent/curriculum.py; default: the five paper tasks)"
    )
    episodes: int = option(DEFAULT_EPISODES, "episodes per task of the default curriculum")
    user_episodes: int = option(DEFAULT_USER_EPISODES, "π_u episodes first on each task of the default curriculum")
    demos: Path | None = option(
        None,
        "demonstrations (sarl teleop --record): the user policy for Q-learning, and θ_u cloned from them for "
        "the PG learners",
    )
    wait: bool = option(False, "stay alive after the curriculum until stopped")
    receive: str = option("channel", "how StepResults are taken in (docs/transport.md)", choices=RECEIVE_MODES)
    pace: str = option("hot", "how to wait for a StepResult (docs/transport.md)", choices=tuple(PACES))
    spin: float | None = option(None, "s to spin for a StepResult before polling (overrides --pace)")
    lead: float | None = option(None, "share of the usual wait to sleep in one go (overrides --pace)")
    link: str = option("router", "peer: a direct link to a co-located environment", choices=LINKS)
    step_timeout: float = option(
        5.0, "s to wait for a StepResult before the episode is abandoned (twice this for a reset)"
    )
    sync: bool = option(
        False,
        "synchronous mode: before each episode, wait for the learner's receipts and its newest policy "
        "(reproducible runs; needs a learner). Without it the agent acts on the newest policy it holds",
    )
    state_dir: Path | None = option(
        None,
        "keep the run's progress and outbox here and resume from them after a restart (same run id and "
        "sequence numbers)",
    )
    record: Path | None = option(
        None,
        "also write every trajectory sent, with its task and start seed, to DIR/trajectories-<robot>.log (for "
        "sarl replay)",
    )

    def __post_init__(self) -> None:
        if not self.step_timeout > 0:
            raise ValueError(f"--step-timeout must be > 0, got {self.step_timeout}")


def resume(agent: AgentService, saved: ProgressFile) -> None:
    """Continue the run `saved` holds (if any), and keep it there after every curriculum step."""
    progress = saved.load()
    if progress is not None:
        agent.runner.resume(progress)
        agent.rt.log.info("resuming run %s at step %d (episode %d, seq %d)", progress.run,
                          progress.units_done, progress.episode, progress.seq)  # fmt: skip
    agent.runner.hooks.on_progress = saved.save


def run(opts: AgentOptions) -> int:
    """Run the curriculum on one robot; the exit status (0 done or stopped, 3 given up: AgentService.run)."""
    setup_logging()
    curriculum = load_curriculum(opts.curriculum, opts.episodes, opts.user_episodes)
    user = load_user_policies(opts.demos)
    if opts.state_dir is not None:
        opts.state_dir.mkdir(parents=True, exist_ok=True)
    session = SessionConfig.from_env(connect=endpoints(opts.connect))
    if opts.link == "peer":
        session = with_peer_link(session, peer_socket(opts.robot, session.connect[0]), serve=False)
    pace = PACES[opts.pace][SERVICE]
    wait = dataclasses.replace(pace, spin=pace.spin if opts.spin is None else opts.spin,
                               lead=pace.lead if opts.lead is None else opts.lead)  # fmt: skip
    outbox = Outbox(opts.state_dir / f"outbox-{opts.robot}.log" if opts.state_dir else None)
    recorder = TrajectoryRecorder(opts.record, opts.robot) if opts.record else None
    try:
        with ServiceRuntime(SERVICE, opts.robot, session) as rt:
            inbox = Inbox(rt, opts.receive, wait)
            agent = AgentService(
                rt, opts.robot, curriculum, user, inbox, opts.step_timeout, outbox, opts.sync, recorder
            )
            if outbox.pending:
                rt.log.info("%d trajectories from before the restart await the learner's receipt", len(outbox.pending))
            if opts.state_dir is not None:
                resume(agent, ProgressFile(opts.state_dir, opts.robot, curriculum))
            status = agent.run()
            while status == 0 and opts.wait and not rt.stopping:
                rt.stop_event.wait(0.2)
    finally:
        outbox.close()
        if recorder is not None:
            recorder.close()
    return status


def main(argv: list[str] | None = None) -> int:
    return run(parse_options(AgentOptions, argv, "sarl agent", "run a curriculum on one robot"))
