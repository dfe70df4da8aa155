"""The environment service: owns pybullet; resets, steps and applies tasks on request.

Its keys are `environment` in schemas/topology.toml. Two modes, two loops over one inbox of typed jobs
(services/inbox.py), all on the main thread:

- ``lockstep`` (training): steps once per Action whose (episode, step) is the current one, as fast as
  physics allows; stale or replayed actions are dropped and counted. A teleop cmd_vel takes the robot over
  from the agent, as ROS's twist_mux does, until teleop falls silent (`takeover.SharedRobot`);
- ``realtime`` (teleop): a fixed control clock applies the latest cmd_vel (zero after 0.5 s without one)
  and starts a new episode when one ends (`realtime.RealtimeRobot`).
"""

from __future__ import annotations

import time

import zenoh

from schemas import keys
from schemas.codec import encode
from schemas.messages import Action, ResetRequest, StepResult, TaskSpec, Twist
from services.environment.core import RobotHolds
from services.environment.lockstep import ActionRefused, LockstepEnv, WrongTask
from services.environment.realtime import RealtimeRobot, next_tick
from services.environment.takeover import SharedRobot
from services.inbox import Asked, Heard, Inbox, job_name
from services.queries import reply_error, reply_ok
from services.runtime import ServiceRuntime

SERVICE = "environment"


class EnvironmentService:
    def __init__(self, rt: ServiceRuntime, robot: str, env: LockstepEnv, inbox: Inbox, realtime: bool):
        self.rt, self.robot, self.env, self.inbox = rt, robot, env, inbox
        self.shared = SharedRobot(env)  # lockstep: teleop may take the robot over
        self.realtime = RealtimeRobot(env) if realtime else None
        self._state_pub = rt.publisher(keys.env_state(robot), express=True)
        self._world_pub = rt.publisher(keys.env_world(robot), express=True)  # (unbatched: ahead of its state)
        inbox.serve_messages(keys.env_reset(robot), ResetRequest, "env/reset")
        inbox.serve_messages(keys.env_task(robot), TaskSpec, "env/task")
        inbox.subscribe_messages(keys.env_cmd_vel(robot), Twist, "env/cmd_vel", ring=1)  # only the newest counts
        if not realtime:
            inbox.subscribe_messages(keys.env_action(robot), Action, "env/action", fifo=4096)
        self._held = False  # the last reset was held for the robot's operator
        self.taken = {"actions": 0, "commands": 0}  # Actions stepped or refused, Twists latched
        robot_figures = getattr(env.core.sim, "figures", dict)  # a ROS 2 robot's (services/ros2/robot_link.py)
        rt.figures = lambda: {"episode": env.episode, "teleop_takeovers": self.shared.takeovers,
                              **{f"{k}_taken": v for k, v in self.taken.items()}, **robot_figures()}  # fmt: skip

    def publish(self, results: list[StepResult]) -> None:
        for result in results:
            if result.step == 0:  # an episode starts: its task first, for listeners that draw it (a viewer)
                self._world_pub.put(encode(self.env.core.task))
            self._state_pub.put(encode(result))

    def reset(self, request: ResetRequest, q: zenoh.Query) -> None:
        try:
            result = self.env.reset(request)
        except WrongTask as exc:
            return reply_error(q, "wrong_task", str(exc))
        except ValueError as exc:  # a start or target the arena cannot hold
            return reply_error(q, "invalid", f"reset failed: {exc}")
        except RobotHolds as exc:  # a robot placed by hand waits for its operator: held, as by teleop
            if not self._held:  # said once, not at every one of the agent's asks
                self.rt.log.info("reset held: %s", exc)
            self._held = True
            return reply_error(q, "teleop_holds", f"reset held: the operator places the robot: {exc}")
        except RuntimeError as exc:  # the simulation failed on it
            return reply_error(q, "internal", f"reset failed: {exc}")
        self._held = False
        if self.realtime is not None:
            result = result.model_copy(update={"controlled_by": "teleop"})
        self.publish([result])
        reply_ok(q, keys.env_reset(self.robot), result)

    def apply_task(self, task: TaskSpec, q: zenoh.Query) -> None:
        """Apply a task; in real time the episode restarts on it at once."""
        try:
            if self.realtime is not None:
                applied, results = self.realtime.task(task)
                self.publish(results)
            else:
                applied = self.env.set_task(task)
        except ValueError as exc:
            return reply_error(q, "invalid", f"task refused: {exc}")
        except RuntimeError as exc:
            return reply_error(q, "internal", f"task refused: {exc}")
        reply_ok(q, keys.env_task(self.robot), applied)
        self.rt.log.info("task applied: %s", applied.name)

    # ------------------------------------------------------------------------------- the loops

    def run(self, period: float) -> None:
        """Serve until stopped: jobs as they come, and a tick every `period` s while the control clock
        runs (always in real time; in lockstep while teleop holds the robot)."""
        self.rt.announce()
        if self.realtime is not None:
            self.publish(self.realtime.start())
        tick = time.monotonic() + period
        while not self.rt.stopping:
            clocked = self.realtime is not None or self.shared.teleop_holds
            job = self.inbox.next(timeout=max(0.0, tick - time.monotonic()) if clocked else 0.1)
            with self.rt.guard(job_name(job), getattr(job, "query", None)):
                self._job_in_realtime(job) if self.realtime is not None else self._job_in_lockstep(job)
            now = time.monotonic()
            if (self.realtime is not None or self.shared.teleop_holds) and now >= tick:
                tick = next_tick(now, tick, period)
                with self.rt.guard("control tick"):
                    self.publish(self.realtime.tick(now) if self.realtime is not None else self.shared.tick(now))
                    if self.realtime is None and not self.shared.teleop_holds:
                        self.rt.log.info("teleop silent: the robot is the agent's again")
            elif not clocked:
                tick = now

    def _job_in_lockstep(self, job) -> None:
        match job:
            case Heard(Action() as action):
                self.taken["actions"] += 1
                try:
                    self.publish(self.shared.action(action))
                except ActionRefused as exc:
                    self.rt.dropped[exc.reason] += 1
            case Heard(Twist() as twist, received):
                self.taken["commands"] += 1
                results = self.shared.command(twist, received)
                if results:
                    self.rt.log.info("teleop took the robot over")
                self.publish(results)
            case Asked(ResetRequest(), q) if self.shared.reset_refusal():
                reply_error(q, "teleop_holds", f"reset refused: {self.shared.reset_refusal()}")
            case Asked(ResetRequest() as request, q):
                self.reset(request, q)
            case Asked(TaskSpec() as task, q):
                self.apply_task(task, q)

    def _job_in_realtime(self, job) -> None:
        match job:
            case Heard(Twist() as twist, received):
                self.taken["commands"] += 1
                self.realtime.command(twist, received)  # type: ignore[union-attr]
            case Asked(ResetRequest(mode="discrete"), q):
                reply_error(q, "refused", "reset refused: real-time mode drives continuous episodes only")
            case Asked(ResetRequest() as request, q):
                self.reset(request, q)
            case Asked(TaskSpec() as task, q):
                self.apply_task(task, q)
