"""The environment service: owns pybullet; resets, steps and applies tasks on request.

Key expressions (robot r):
- queryable ``sarl/r/env/reset``  ResetRequest -> StepResult
- queryable ``sarl/r/env/task``   TaskSpec -> TaskSpec (takes effect from the next reset)
- subscribes ``sarl/r/env/action`` (lockstep) and ``sarl/r/env/cmd_vel`` (real-time)
- publishes ``sarl/r/env/state``  StepResult after every reset and step

Modes: ``lockstep`` (training) steps once per Action whose (episode, step) matches, as fast as physics
allows; ``realtime`` (teleop) runs a 10 Hz clock, applies the latest cmd_vel (zero after 0.5 s without
one) and starts a new episode when one ends. Callbacks only decode and enqueue; the main thread does
all physics.
"""

from __future__ import annotations

import argparse
import contextlib
import queue
import time
from dataclasses import dataclass

import numpy as np

from schemas import keys
from schemas.codec import encode
from schemas.messages import Action, ResetRequest, StepResult, TaskSpec, Twist
from services.environment.config import EnvConfig
from services.environment.core import RescueEnvCore
from services.environment.realtime import CommandLatch, lockstep_refusal
from services.runtime import ServiceRuntime, reply_error, reply_ok, setup_logging
from services.session import SessionConfig
from services.world_control.tasks import paper_task

SERVICE = "environment"


def declared_keys(robot: str) -> dict[str, list[str]]:
    return {
        "publishes": [keys.env_state(robot)],
        "subscribes": [keys.env_action(robot), keys.env_cmd_vel(robot)],
        "queryables": [keys.env_reset(robot), keys.env_task(robot)],
        "queries": [],
    }


@dataclass
class _Job:
    kind: str  # "reset" | "task" | "action"
    message: object
    query: object = None


class EnvironmentService:
    def __init__(self, rt: ServiceRuntime, robot: str, mode: str, config: EnvConfig, control_hz: float = 10.0):
        if mode not in ("lockstep", "realtime"):
            raise ValueError(f"mode must be lockstep or realtime, got {mode!r}")
        self.rt, self.robot, self.mode = rt, robot, mode
        self.core = RescueEnvCore(config, paper_task(1))
        self.jobs: queue.Queue[_Job] = queue.Queue(maxsize=1024)
        self.latch = CommandLatch()
        self.period = 1.0 / control_hz
        self.episode = -1
        self.steps_done = 0
        self._state_pub = rt.publisher(keys.env_state(robot), express=True)
        rt.queryable(keys.env_reset(robot), self._on_reset)
        rt.queryable(keys.env_task(robot), self._on_task)
        rt.subscribe(keys.env_action(robot), self._on_action)
        rt.subscribe(keys.env_cmd_vel(robot), self._on_cmd_vel)

    # ------------------------------------------------------------------ callbacks: decode, enqueue

    def _on_reset(self, q) -> None:
        req = self.rt.decode_query(q, ResetRequest, "env/reset")
        if req is None:
            return
        self._enqueue(_Job("reset", req, q))

    def _on_task(self, q) -> None:
        task = self.rt.decode_query(q, TaskSpec, "env/task")
        if task is None:
            return
        self._enqueue(_Job("task", task, q))

    def _on_action(self, sample) -> None:
        action = self.rt.decode_or_drop(Action, sample.payload.to_bytes(), "env/action")
        if action is not None:
            self._enqueue(_Job("action", action))

    def _on_cmd_vel(self, sample) -> None:
        twist = self.rt.decode_or_drop(Twist, sample.payload.to_bytes(), "env/cmd_vel")
        if twist is not None:
            self.latch.update(twist, time.monotonic())

    def _enqueue(self, job: _Job) -> None:
        try:
            self.jobs.put_nowait(job)
        except queue.Full:
            self.rt.dropped["queue full"] += 1
            if job.query is not None:
                reply_error(job.query, "environment busy: job queue full")

    # ------------------------------------------------------------------------- work (main thread)

    def run(self) -> None:
        self.rt.announce()
        if self.mode == "realtime":
            self._reset(ResetRequest(robot=self.robot, episode=0, seed=0, max_steps=100_000))
        next_tick = time.monotonic()
        while not self.rt.stopping:
            timeout = 0.1 if self.mode == "lockstep" else max(0.0, next_tick - time.monotonic())
            with contextlib.suppress(queue.Empty):
                self._handle(self.jobs.get(timeout=timeout))
            now = time.monotonic()
            if self.mode == "realtime" and now >= next_tick:
                # a fixed 10 Hz grid; after a stall (a slow reset) skip the missed ticks instead of bursting
                next_tick = next_tick + self.period if now - next_tick < self.period else now + self.period
                self._tick()

    def _handle(self, job: _Job) -> None:
        if job.kind == "reset":
            try:
                reply_ok(job.query, keys.env_reset(self.robot), self._reset(job.message))
            except (ValueError, RuntimeError) as exc:
                reply_error(job.query, f"reset failed: {exc}")
        elif job.kind == "task":
            try:
                applied = self.core.set_task(job.message)
                if self.mode == "realtime":
                    self._reset(
                        ResetRequest(
                            robot=self.robot, episode=self.episode + 1, seed=self.episode + 1, max_steps=100_000
                        )
                    )
                reply_ok(job.query, keys.env_task(self.robot), applied)
                self.rt.log.info("task applied: %s", applied.name)
            except ValueError as exc:
                reply_error(job.query, f"task refused: {exc}")
        elif job.kind == "action" and self.mode == "lockstep":
            self._act(job.message)

    def _reset(self, req: ResetRequest) -> StepResult:
        start = None if req.start is None else (req.start.x, req.start.y, req.start.yaw)
        target = None if req.target is None else (req.target.x, req.target.y)
        outcome = self.core.reset(np.random.default_rng(req.seed), req.mode, start, target, req.max_steps)
        self.episode, self.steps_done = req.episode, 0
        return self._publish(outcome)

    def _act(self, action: Action) -> None:
        last = self.core.last
        refusal = lockstep_refusal(
            action.episode,
            action.step,
            self.episode,
            None if last is None else last.step,
            last is not None and (last.terminated or last.truncated),
        )
        if refusal is not None:
            self.rt.dropped[refusal] += 1
            return
        try:
            if self.core.mode == "discrete":
                if action.discrete is None:
                    raise ValueError("discrete episode needs Action.discrete")
                outcome = self.core.step_discrete(action.discrete)
            else:
                outcome = self.core.step(action.linear, action.angular)
        except (ValueError, RuntimeError) as exc:
            self.rt.dropped["bad action"] += 1
            self.rt.log.warning("action refused: %s", exc)
            return
        self._publish(outcome)

    def _tick(self) -> None:
        last = self.core.last
        if last is None:
            return
        if last.terminated or last.truncated:
            self._reset(
                ResetRequest(robot=self.robot, episode=self.episode + 1, seed=self.episode + 1, max_steps=100_000)
            )
            return
        self._publish(self.core.step(*self.latch.command(time.monotonic())))

    def _publish(self, outcome) -> StepResult:
        msg = outcome.as_message(self.robot, self.episode, self.core.task.index)
        self._state_pub.put(encode(msg))
        self.steps_done += 1
        return msg

    def close(self) -> None:
        self.core.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="sarl environment", description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default=keys.DEFAULT_ROBOT)
    parser.add_argument("--mode", choices=["lockstep", "realtime"], default="lockstep")
    parser.add_argument("--connect", help="zenoh endpoint(s), comma-separated (default tcp/127.0.0.1:7447)")
    parser.add_argument("--physics-hz", type=int, default=240)
    parser.add_argument("--control-hz", type=int, default=10)
    args = parser.parse_args(argv)
    setup_logging()
    config = EnvConfig(physics_hz=args.physics_hz, control_hz=args.control_hz)
    session = SessionConfig.from_env(connect=tuple(args.connect.split(",")) if args.connect else None)
    with ServiceRuntime(SERVICE, args.robot, session) as rt:
        service = EnvironmentService(rt, args.robot, args.mode, config, args.control_hz)
        try:
            service.run()
        finally:
            service.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
