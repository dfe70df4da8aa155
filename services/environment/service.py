"""The environment service: owns pybullet; resets, steps and applies tasks on request.

Its keys are `environment` in schemas/topology.toml. Two modes, two loops:

- ``lockstep`` (training): steps once per Action whose (episode, step) is the current one, as fast as
  physics allows (`lockstep.LockstepEnv`); stale or replayed actions are dropped and counted. A teleop
  cmd_vel takes the robot over from the agent, as ROS's twist_mux does, until teleop falls silent
  (`mux.py`, `takeover.py`);
- ``realtime`` (teleop): a fixed control clock applies the latest cmd_vel (zero after 0.5 s without one)
  and starts a new episode when one ends (`realtime.py`).

All work runs on the main thread from one inbox of typed jobs (services/inbox.py).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass

import zenoh

from schemas import keys
from schemas.codec import encode
from schemas.messages import Action, ResetRequest, StepResult, TaskSpec, Twist
from services.environment.config import REWARD_OPTIONS, EnvConfig
from services.environment.core import RescueEnvCore
from services.environment.lockstep import ActionRefused, LockstepEnv
from services.environment.realtime import CommandLatch, next_episode, next_tick, realtime_reset
from services.environment.takeover import SharedRobot
from services.inbox import PACES, RECEIVE_MODES, Inbox, Wait
from services.queries import reply_error, reply_ok
from services.runtime import ServiceRuntime, run_command, setup_logging
from services.session import LINKS, SessionConfig, peer_socket, with_peer_link
from services.world_control.tasks import paper_task

SERVICE = "environment"


@dataclass(frozen=True)
class Reset:
    request: ResetRequest
    query: zenoh.Query


@dataclass(frozen=True)
class ApplyTask:
    task: TaskSpec
    query: zenoh.Query


@dataclass(frozen=True)
class Step:
    action: Action


@dataclass(frozen=True)
class Drive:
    twist: Twist
    received: float  # time.monotonic() when it arrived


class EnvironmentService:
    """The declarations and the decoding shared by both loops."""

    def __init__(self, rt: ServiceRuntime, robot: str, core: RescueEnvCore, inbox: Inbox, realtime: bool):
        self.rt, self.robot, self.inbox, self.realtime = rt, robot, inbox, realtime
        self.env = LockstepEnv(core, robot)
        self._state_pub = rt.publisher(keys.env_state(robot), express=True)
        inbox.serve(keys.env_reset(robot), self._reset_job)
        inbox.serve(keys.env_task(robot), self._task_job)
        self.taken = {"actions": 0, "commands": 0}  # Actions stepped or refused, Twists latched
        rt.figures = lambda: {
            "episode": self.env.episode,
            "teleop_takeovers": self.shared.takeovers,
            **{f"{k}_taken": v for k, v in self.taken.items()},
        }
        self.shared = SharedRobot(self.env)  # lockstep: teleop may take the robot over (takeover.py)
        inbox.subscribe(keys.env_cmd_vel(robot), self._drive_job, ring=1)  # only the newest command matters
        if not realtime:
            inbox.subscribe(keys.env_action(robot), self._step_job, fifo=4096)

    def _reset_job(self, q) -> Reset | None:
        req = self.rt.decode_query(q, ResetRequest, "env/reset")
        return None if req is None else Reset(req, q)

    def _task_job(self, q) -> ApplyTask | None:
        task = self.rt.decode_query(q, TaskSpec, "env/task")
        return None if task is None else ApplyTask(task, q)

    def _step_job(self, sample) -> Step | None:
        action = self.rt.decode_or_drop(Action, sample.payload, "env/action")
        return None if action is None else Step(action)

    def _drive_job(self, sample) -> Drive | None:
        twist = self.rt.decode_or_drop(Twist, sample.payload, "env/cmd_vel")
        return None if twist is None else Drive(twist, time.monotonic())

    def publish(self, result: StepResult) -> StepResult:
        if self.realtime:  # in real time only teleop drives
            result = result.model_copy(update={"controlled_by": "teleop"})
        self._state_pub.put(encode(result))
        return result

    def reset(self, job: Reset) -> None:
        try:
            reply_ok(job.query, keys.env_reset(self.robot), self.publish(self.env.reset(job.request)))
        except ValueError as exc:  # a start or target the arena cannot hold, a step limit out of bounds
            reply_error(job.query, "invalid", f"reset failed: {exc}")
        except RuntimeError as exc:  # the simulation failed on it
            reply_error(job.query, "internal", f"reset failed: {exc}")

    def apply_task(self, job: ApplyTask, then_reset: ResetRequest | None = None) -> None:
        """Apply a task; in real time (`then_reset`) the episode restarts on it at once."""
        try:
            applied = self.env.set_task(job.task)
            if then_reset is not None:
                self.publish(self.env.reset(then_reset))
        except ValueError as exc:
            return reply_error(job.query, "invalid", f"task refused: {exc}")
        except RuntimeError as exc:
            return reply_error(job.query, "internal", f"task refused: {exc}")
        reply_ok(job.query, keys.env_task(self.robot), applied)
        self.rt.log.info("task applied: %s", applied.name)

    # ------------------------------------------------------------------------------- the loops

    def run_lockstep(self, period: float) -> None:
        """Step on the agent's actions; while teleop holds the robot, on a `period` clock instead."""
        self.rt.announce()
        tick = time.monotonic()
        while not self.rt.stopping:
            job = self.inbox.next(timeout=max(0.0, tick - time.monotonic()) if self.shared.teleop_holds else 0.1)
            with self.rt.guard(type(job).__name__, getattr(job, "query", None)):
                self._lockstep_job(job)
            now = time.monotonic()
            if self.shared.teleop_holds and now >= tick:
                tick = next_tick(now, tick, period)
                with self.rt.guard("teleop tick"):
                    self._publish_all(self.shared.tick(now))
                    if not self.shared.teleop_holds:
                        self.rt.log.info("teleop silent: the robot is the agent's again")
            elif not self.shared.teleop_holds:
                tick = now

    def _lockstep_job(self, job) -> None:
        match job:
            case Step(action):
                self.taken["actions"] += 1
                try:
                    self._publish_all(self.shared.action(action))
                except ActionRefused as exc:
                    self.rt.dropped[exc.reason] += 1
            case Drive(twist, received):
                self.taken["commands"] += 1
                results = self.shared.command(twist, received)
                if results:
                    self.rt.log.info("teleop took the robot over")
                self._publish_all(results)
            case Reset(_, q) if self.shared.reset_refusal():
                reply_error(q, "teleop_holds", f"reset refused: {self.shared.reset_refusal()}")
            case Reset() as job:
                self.reset(job)
            case ApplyTask() as job:
                self.apply_task(job)

    def _publish_all(self, results: list[StepResult]) -> None:
        for result in results:
            self.publish(result)

    def run_realtime(self, period: float) -> None:
        self.rt.announce()
        latch = CommandLatch()
        self.publish(self.env.reset(realtime_reset(self.robot, 0)))
        tick = time.monotonic() + period
        while not self.rt.stopping:
            job = self.inbox.next(timeout=max(0.0, tick - time.monotonic()))
            with self.rt.guard(type(job).__name__, getattr(job, "query", None)):
                self._realtime_job(job, latch)
            now = time.monotonic()
            if now >= tick:
                tick = next_tick(now, tick, period)
                with self.rt.guard("control tick"):
                    self._tick(latch, now)

    def _realtime_job(self, job, latch: CommandLatch) -> None:
        match job:
            case Drive(twist, received):
                self.taken["commands"] += 1
                latch.update(twist, received)
            case Reset(request, q) if request.mode != "continuous":
                reply_error(q, "refused", "reset refused: real-time mode drives continuous episodes only")
            case Reset() as job:
                self.reset(job)
            case ApplyTask() as job:
                self.apply_task(job, then_reset=realtime_reset(self.robot, next_episode(self.env.episode)))

    def _tick(self, latch: CommandLatch, now: float) -> None:
        last = self.env.core.last
        if last is None:
            return
        if last.terminated or last.truncated:
            self.publish(self.env.reset(realtime_reset(self.robot, next_episode(self.env.episode))))
            return
        linear, angular = latch.command(now)
        action = Action(robot=self.robot, episode=self.env.episode, step=last.step, linear=linear, angular=angular)
        self.publish(self.env.step(action))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="sarl environment", description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default=keys.DEFAULT_ROBOT)
    parser.add_argument("--mode", choices=["lockstep", "realtime"], default="lockstep")
    parser.add_argument("--connect", help="zenoh endpoint(s), comma-separated (default tcp/127.0.0.1:7447)")
    parser.add_argument("--physics-hz", type=int, default=240)
    parser.add_argument("--control-hz", type=int, default=10)
    parser.add_argument(
        "--reward",
        choices=REWARD_OPTIONS,
        default="paper",
        help="continuous-mode reward option (docs/learning.md, 'Reward options'); paper by default",
    )
    parser.add_argument("--receive", choices=RECEIVE_MODES, default="channel", help="how messages are taken in")
    parser.add_argument("--pace", choices=PACES, default="hot", help="lockstep: how to wait (docs/transport.md)")
    parser.add_argument("--spin", type=float, help="lockstep: s to spin for the next action (overrides --pace)")
    parser.add_argument("--link", choices=LINKS, default="router", help="peer: a direct link for a co-located agent")
    args = parser.parse_args(argv)
    setup_logging()
    try:
        config = EnvConfig(physics_hz=args.physics_hz, control_hz=args.control_hz, reward=args.reward)
    except ValueError as exc:
        parser.error(str(exc))
    session = SessionConfig.from_env(connect=tuple(args.connect.split(",")) if args.connect else None)
    if args.link == "peer":
        session = with_peer_link(session, peer_socket(args.robot, session.connect[0]), serve=True)
    realtime = args.mode == "realtime"
    core = RescueEnvCore(config, paper_task(1))
    try:
        with ServiceRuntime(SERVICE, args.robot, session) as rt:
            wait = PACES[args.pace][SERVICE]
            if realtime or args.spin is not None:
                wait = Wait(spin=0.0 if realtime else args.spin, lead=wait.lead)
            inbox = Inbox(rt, args.receive, wait)
            service = EnvironmentService(rt, args.robot, core, inbox, realtime)
            if realtime:
                service.run_realtime(1.0 / config.control_hz)
            else:
                service.run_lockstep(1.0 / config.control_hz)
    finally:
        core.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(run_command(main, "sarl environment"))
