"""The learner service: consumes trajectories, fits the active algorithm, publishes policies.

Key expressions:
- subscribes ``sarl/*/agent/trajectory`` (every robot)
- publishes ``sarl/learner/policy/<algorithm>/<task>`` PolicyParams whenever a task's policy changes
- queryable ``sarl/learner/policy/**``: the current PolicyParams of a task (``.../<any>/<task>``)
- queryable ``sarl/learner/control``: LearnerCommand -> LearnerStatus (status, checkpoint, swap)

Trajectories and commands go through one queue, worked by the main thread, so a swap falls between two
trajectories: none is lost or applied twice.
"""

from __future__ import annotations

import argparse
import queue
from pathlib import Path

import numpy as np
import zenoh

from schemas import keys
from schemas.codec import encode
from schemas.messages import LearnerCommand, Trajectory
from services.learner.hub import LearnerHub
from services.runtime import ServiceRuntime, reply_error, reply_ok, setup_logging
from services.session import SessionConfig

SERVICE = "learner"


def declared_keys() -> dict[str, list[str]]:
    return {
        "publishes": [keys.LEARNER_POLICY_ALL],
        "subscribes": [keys.AGENT_TRAJECTORY_ALL],
        "queryables": [keys.LEARNER_CONTROL, keys.LEARNER_POLICY_ALL],
        "queries": [],
    }


class LearnerService:
    def __init__(
        self, rt: ServiceRuntime, hub: LearnerHub, checkpoint_dir: Path | None = None, checkpoint_every: int = 100
    ):
        self.rt, self.hub, self.checkpoint_dir = rt, hub, checkpoint_dir
        self.checkpoint_every = checkpoint_every
        self.jobs: queue.Queue = queue.Queue()
        rt.subscribe(keys.AGENT_TRAJECTORY_ALL, self._on_trajectory)
        rt.queryable(keys.LEARNER_CONTROL, self._on_control)
        rt.queryable(keys.LEARNER_POLICY_ALL, self._on_policy_query)

    def _on_trajectory(self, sample) -> None:
        traj = self.rt.decode_or_drop(Trajectory, sample.payload.to_bytes(), "agent/trajectory")
        if traj is not None:
            self.jobs.put(("trajectory", traj, None))

    def _on_control(self, q) -> None:
        cmd = self.rt.decode_query(q, LearnerCommand, "learner/control")
        if cmd is None:
            return
        self.jobs.put(("control", cmd, q))

    def _on_policy_query(self, q) -> None:
        try:
            task = keys.task_of_policy_key(str(q.key_expr))
        except ValueError as exc:
            return reply_error(q, str(exc))
        self.jobs.put(("policy", task, q))

    def _publish(self, params_list) -> None:
        assert self.rt.session is not None
        for params in params_list:
            self.rt.session.put(
                keys.learner_policy(params.algorithm, params.task_index),
                encode(params),
                congestion_control=zenoh.CongestionControl.BLOCK,
            )

    def run(self) -> None:
        self.rt.announce()
        while not self.rt.stopping:
            try:
                kind, message, q = self.jobs.get(timeout=0.1)
            except queue.Empty:
                continue
            if kind == "trajectory":
                self._consume(message)
            elif kind == "policy":
                params = self.hub.policy(message)
                reply_ok(q, keys.learner_policy(params.algorithm, params.task_index), params)
            else:
                self._command(message, q)

    def _consume(self, traj: Trajectory) -> None:
        try:
            self._publish(self.hub.consume(traj))
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:  # a bad batch must not kill the run
            self.rt.dropped["unlearnable trajectory"] += 1
            self.rt.log.error("trajectory %s/%s seq %d not learned: %s", traj.robot, traj.run, traj.seq, exc)
            return
        if self.checkpoint_dir is not None and self.checkpoint_every and self.hub.consumed % self.checkpoint_every == 0:
            self.hub.checkpoint(self.checkpoint_dir)  # bounds what a crash can lose

    def _command(self, cmd: LearnerCommand, q) -> None:
        try:
            if cmd.command == "status":
                status = self.hub.status()
            elif cmd.command == "swap":
                assert cmd.algorithm is not None
                status, params = self.hub.swap(cmd.algorithm)
                self._publish(params)
                self.rt.log.info("%s (carried over: %s)", status.message, "; ".join(status.carried_over))
            else:
                path = Path(cmd.path) if cmd.path else self.checkpoint_dir
                if path is None:
                    return reply_error(q, "checkpoint needs a path (none given and no --checkpoint-dir)")
                status = self.hub.checkpoint(path)
            reply_ok(q, keys.LEARNER_CONTROL, status)
        except (ValueError, OSError) as exc:
            reply_error(q, f"{cmd.command} failed: {exc}")

    def final_checkpoint(self) -> None:
        if self.checkpoint_dir is not None:
            self.hub.checkpoint(self.checkpoint_dir)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="sarl learner", description="fit the active algorithm, publish policies")
    parser.add_argument("--algorithm", choices=["q-learning", "reinforce", "pg-ella"], default="pg-ella")
    parser.add_argument("--connect", help="zenoh endpoint(s), comma-separated")
    parser.add_argument(
        "--checkpoint-dir",
        type=Path,
        help="checkpoint directory: resumed from if it holds one, written every --checkpoint-every "
        "trajectories and on exit",
    )
    parser.add_argument("--checkpoint-every", type=int, default=100, help="trajectories between checkpoints")
    parser.add_argument("--restore", type=Path, help="start from a checkpoint directory")
    parser.add_argument("--demos", type=Path, help="demonstration file for the Q-learning user policy")
    args = parser.parse_args(argv)
    setup_logging()
    factories = {}
    if args.demos:
        from services.learner.demonstrations import load_demonstrations
        from services.learner.q_learning import DemonstrationPolicy

        demo = DemonstrationPolicy()
        for d in load_demonstrations(args.demos):
            demo.add(d.discrete_states, d.action_indices)
        factories["q-learning"] = {"user": demo}
    resume = args.restore or (
        args.checkpoint_dir if args.checkpoint_dir and (args.checkpoint_dir / "hub.json").exists() else None
    )
    hub = LearnerHub.restore(resume) if resume else LearnerHub(args.algorithm, factories)
    session = SessionConfig.from_env(connect=tuple(args.connect.split(",")) if args.connect else None)
    with ServiceRuntime(SERVICE, "0", session) as rt:
        if resume:
            rt.log.info("resumed from %s: %s", resume, hub.status().message)
        service = LearnerService(rt, hub, args.checkpoint_dir, args.checkpoint_every)
        try:
            service.run()
        finally:
            service.final_checkpoint()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
