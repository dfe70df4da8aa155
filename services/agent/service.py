"""The agent service: runs the curriculum, acts, ships trajectories, applies the learner's policies.

Its keys are `agent` in schemas/topology.toml. The episode loop is `runner.AgentRunner` (the same one the
in-process runs use) over `link.RemoteEnv`; this shell keeps the newest PolicyParams per task from the
learner's publications (asking its queryable once for a task it has none for) and publishes every
Trajectory (per-run seq 0, 1, 2, ...) with its EpisodeMetrics.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import threading
import time
from pathlib import Path

import pydantic
import zenoh

from schemas import keys
from schemas.codec import encode
from schemas.messages import PolicyParams, TaskRequest, TaskSpec, Trajectory, TrajectoryAck
from services.agent.curriculum import Curriculum, UserPolicies, lifelong_paper_curriculum
from services.agent.link import RemoteEnv
from services.agent.outbox import Outbox
from services.agent.progress import ProgressFile
from services.agent.rollout import StopRequested, episode_metrics
from services.agent.runner import AgentRunner, LatestPolicies, NoProgress, episode_start
from services.agent.trajectory_recorder import TrajectoryRecorder
from services.inbox import PACES, RECEIVE_MODES, Inbox
from services.policies import from_params
from services.queries import QueryError
from services.runtime import ServiceRuntime, run_command, setup_logging
from services.session import LINKS, SessionConfig, peer_socket, with_peer_link

SERVICE = "agent"


class PolicyCache:
    """The learner's publications, newest per task (`LatestPolicies`); for a task with none yet, the
    learner's policy queryable is asked once."""

    def __init__(self, rt: ServiceRuntime):
        self.rt, self.latest = rt, LatestPolicies()
        rt.subscribe(keys.LEARNER_POLICY_ALL, self._on_policy)

    def _on_policy(self, sample) -> None:
        params = self.rt.decode_or_drop(PolicyParams, sample.payload, "learner/policy")
        if params is not None:
            self.offer(params)

    def offer(self, params: PolicyParams) -> None:
        """Keep a policy that the agent can run (`from_params` accepts it); count and drop any other."""
        try:
            from_params(params)
        except ValueError as exc:
            return self.rt.count_drop("learner/policy", f"unusable {params.algorithm} policy: {exc}")
        self.latest.offer(params)

    def fresh(self, task: int) -> PolicyParams | None:
        """The learner's policy for `task` as of now: it answers after the trajectories already sent
        (one queue), so an evaluation never runs a policy one update old. Falls back to the newest held."""
        with contextlib.suppress(QueryError):
            self.offer(self.rt.query(keys.learner_policy_query(task), None, PolicyParams, 5.0))
        return self.latest.get(task)

    def get(self, task: int) -> PolicyParams | None:
        params = self.latest.get(task)
        if params is not None:
            return params
        try:
            params = self.rt.query(keys.learner_policy_query(task), None, PolicyParams, 1.0)
        except QueryError:
            return None
        self.offer(params)
        return self.latest.get(task)


class AgentService:
    def __init__(
        self,
        rt: ServiceRuntime,
        robot: str,
        curriculum: Curriculum,
        user: UserPolicies,
        inbox: Inbox,
        step_timeout: float = 5.0,
        outbox: Outbox | None = None,
        sync: bool = False,
        recorder: TrajectoryRecorder | None = None,
    ):
        self.rt, self.robot, self.recorder = rt, robot, recorder
        self.task_spec: TaskSpec | None = None  # the task in force, for the recording
        self.outbox = outbox if outbox is not None else Outbox()
        self.learner_alive = False
        self.drain_timeout = 10.0  # s the agent waits at its curriculum's end for the last receipts
        self.select_patience = max(5.0, 4 * step_timeout)  # s to keep asking world_control to apply a task
        self.policies = PolicyCache(rt)
        self.env = RemoteEnv(rt, robot, inbox, step_timeout=step_timeout, reset_timeout=2 * step_timeout)
        self._traj_pub = rt.publisher(keys.agent_trajectory(robot), congestion_control=zenoh.CongestionControl.BLOCK)
        self._metrics_pub = rt.publisher(keys.agent_metrics(robot), congestion_control=zenoh.CongestionControl.BLOCK)
        self.runner = AgentRunner(
            self.env,
            curriculum,
            policy_for=self.synced_policy if sync else self.policies.get,
            select_task=self.select_task,
            emit=self.publish,
            robot=robot,
            user=user,
            stop=lambda: rt.stopping,
            on_task=self._on_task,
            evaluated=self.publish_evaluation,
            fresh_policy_for=self.synced_policy if sync else self.policies.fresh,
            on_lost=lambda episode, exc: rt.log.warning("episode %d abandoned, not sent: %s", episode, exc),
        )

        rt.subscribe(keys.learner_ack(robot), self._on_ack)
        rt.watch_token(keys.alive("learner", "0"), self._on_learner)
        threading.Thread(target=self._resend_loop, name="resend", daemon=True).start()
        rt.figures = lambda: {
            "episodes": self.runner.episode,
            "trajectories_sent": self.runner.seq,
            "episodes_abandoned": self.runner.lost,
            "awaiting_receipt": len(self.outbox.pending),
            "resent": self.outbox.resent,
        }

    def _on_task(self, index: int, spec: TaskSpec) -> None:
        self.task_spec = spec
        self.rt.log.info("task %d: %s", index, spec.name)

    # ------------------------------------------------ the outbox: receipts and resends (outbox.py)

    def _on_ack(self, sample) -> None:
        ack = self.rt.decode_or_drop(TrajectoryAck, sample.payload, "learner/ack")
        if ack is None:
            return
        if ack.robot != self.robot:
            return self.rt.count_drop("learner/ack", f"a receipt for robot {ack.robot} on {self.robot}'s key")
        self.outbox.acknowledge(ack)

    def _on_learner(self, alive: bool) -> None:
        self.learner_alive = alive
        if alive and self.outbox.pending:
            self.rt.log.info("learner up: resending %d unacknowledged trajectories", len(self.outbox.pending))
            self.outbox.resend_all()

    def _resend_loop(self) -> None:
        """Resend what is due while the learner is up (while it is away, its return resends everything)."""
        while not self.rt.stop_event.wait(0.25):
            if not self.learner_alive:
                continue
            with self.rt.guard("resend"):
                for payload in self.outbox.due(time.monotonic()):
                    self._traj_pub.put(payload)

    def select_task(self, index: int) -> TaskSpec:
        """Apply task `index` through world_control, asking again for `select_patience` s while it or the
        environment does not answer (a restart takes a second or two); a refusal (an unknown task) is
        raised at once."""
        deadline = time.monotonic() + self.select_patience
        while True:
            try:
                return self.rt.query(keys.WORLD_TASK, TaskRequest(index=index, robot=self.robot), TaskSpec, 15.0)
            except QueryError as exc:
                if not exc.transient or time.monotonic() > deadline or self.rt.stopping:
                    raise
                self.rt.log.warning("task %d: world_control does not answer; asking again", index)
                self.rt.stop_event.wait(0.5)

    def synced_policy(self, task: int) -> PolicyParams | None:
        """The synchronous mode (`--sync`): wait until the learner has receipted every trajectory sent, then
        ask it for the task's policy, again until it answers. So each episode acts with the policy that
        follows every update before it, whatever the timing, and a run is reproducible (docs/reliability.md)."""
        while not self.outbox.wait_empty(0.5):
            if self.rt.stopping:
                raise StopRequested("stopped while waiting for the learner's receipts")
        while True:
            try:
                params = self.rt.query(keys.learner_policy_query(task), None, PolicyParams, 5.0)
            except QueryError as exc:
                if self.rt.stopping:
                    raise StopRequested("stopped while waiting for the learner's policy") from exc
                self.rt.log.warning("task %d: no policy from the learner (%s); asking again", task, exc)
                self.rt.stop_event.wait(0.5)
                continue
            self.policies.offer(params)  # an unusable one is counted and dropped: act on the one held
            return self.policies.latest.get(task)

    def publish(self, traj: Trajectory) -> None:
        """Keep the trajectory in the outbox (on disk with --state-dir), then send it with its metrics."""
        full = lambda n: self.rt.log.warning("%d trajectories unacknowledged: waiting for the learner", n)  # noqa: E731
        if not self.outbox.wait_for_room(lambda: self.rt.stopping, full):
            raise StopRequested("stopped while waiting for the learner's receipts")
        payload = encode(traj)
        self.outbox.add(traj.run, traj.seq, payload, time.monotonic())
        self._traj_pub.put(payload)
        self._metrics_pub.put(encode(episode_metrics(traj)))
        if self.recorder is not None and self.task_spec is not None:
            _, start_seed = episode_start(self.runner.curriculum.seed, self.robot, traj.seq)
            self.recorder.add(traj, self.task_spec, start_seed)

    def publish_evaluation(self, traj: Trajectory, phase: str) -> None:
        """An evaluation episode: its metrics only; the learner never sees evaluation starts."""
        self._metrics_pub.put(encode(episode_metrics(traj, phase)))

    def run(self) -> int:
        """Run the whole curriculum; returns the exit status: 0 when done or stopped, 3 when episode after
        episode was lost (the supervisor then restarts the agent)."""
        self.rt.announce()
        status, outcome = 0, "done"
        try:
            self.runner.run()
        except StopRequested:
            outcome = "interrupted"
        except NoProgress as exc:
            self.rt.log.error("%s; exiting", exc)
            status, outcome = 3, "given up"
        r = self.runner
        self.rt.log.info("curriculum %s: %d episodes, %d trajectories sent, %d episodes abandoned",
                         outcome, r.episode, r.seq, r.lost)  # fmt: skip
        drain = self.drain_timeout if self.learner_alive and not self.rt.stopping else 0.0
        if self.outbox.pending and not self.outbox.wait_empty(drain):
            self.rt.log.warning("%d trajectories still unacknowledged after %.0f s%s", len(self.outbox.pending),
                                drain, "; kept on disk" if self.outbox.log else "")  # fmt: skip
        return status


def load_curriculum(path: Path | None, episodes: int | None, user_episodes: int | None) -> Curriculum:
    if path is not None:
        try:
            return Curriculum.model_validate(json.loads(Path(path).read_text()))
        except pydantic.ValidationError as exc:  # one line, each wrong field named
            wrong = "; ".join(f"{'.'.join(map(str, e['loc'])) or '(top)'}: {e['msg']}" for e in exc.errors())
            raise SystemExit(f"bad curriculum {path}: {wrong}") from None
        except (OSError, ValueError) as exc:
            raise SystemExit(f"bad curriculum {path}: {exc}") from exc
    return lifelong_paper_curriculum(episodes or 30, 10 if user_episodes is None else user_episodes)


def load_user(path: Path | None) -> UserPolicies:
    """The user policies: θ_u and π_u from a demonstration file, or the hand-found θ_u."""
    if path is None:
        return UserPolicies()
    from services.demonstrations import load_demonstrations, user_policies

    try:
        demonstrations, theta = user_policies(load_demonstrations(path))
    except ValueError as exc:
        raise SystemExit(f"bad demonstrations: {exc}") from exc
    return UserPolicies(demonstrations=demonstrations) if theta is None else UserPolicies(theta, demonstrations)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="sarl agent", description="run a curriculum on one robot")
    parser.add_argument("--robot", default=keys.DEFAULT_ROBOT)
    parser.add_argument("--connect", help="zenoh endpoint(s), comma-separated")
    parser.add_argument("--curriculum", type=Path, help="curriculum JSON (default: the five paper tasks)")
    parser.add_argument("--episodes", type=int, help="episodes per task of the default curriculum")
    parser.add_argument("--user-episodes", type=int, help="π_u episodes first on each task (default 10)")
    parser.add_argument(
        "--demos",
        type=Path,
        help="demonstrations (sarl teleop --record): the user policy for "
        "Q-learning, and θ_u cloned from them for the PG learners",
    )
    parser.add_argument("--wait", action="store_true", help="stay alive after the curriculum until stopped")
    parser.add_argument("--receive", choices=RECEIVE_MODES, default="channel", help="how StepResults are taken in")
    parser.add_argument("--pace", choices=PACES, default="hot", help="how to wait for a StepResult")
    parser.add_argument("--spin", type=float, help="s to spin for a StepResult before polling (overrides --pace)")
    parser.add_argument("--lead", type=float, help="share of the usual wait to sleep in one go (overrides --pace)")
    parser.add_argument("--link", choices=LINKS, default="router", help="peer: a direct link to a co-located env")
    parser.add_argument(
        "--step-timeout",
        type=float,
        default=5.0,
        help="s to wait for a StepResult before the episode is abandoned (twice this for a reset)",
    )
    parser.add_argument(
        "--sync",
        action="store_true",
        help="synchronous mode: before each episode, wait for the learner's receipts and its newest policy "
        "(reproducible runs; needs a learner). Default: asynchronous, act on the newest policy held",
    )
    parser.add_argument(
        "--state-dir",
        type=Path,
        help="keep the run's progress here and resume from it after a restart (same run id and sequence numbers)",
    )
    parser.add_argument(
        "--record",
        type=Path,
        help="also write every trajectory sent, with its task and start seed, to DIR/trajectories-<robot>.log "
        "(for sarl replay)",
    )
    args = parser.parse_args(argv)
    if args.state_dir is not None:
        args.state_dir.mkdir(parents=True, exist_ok=True)
    if not args.step_timeout > 0:
        parser.error(f"--step-timeout must be > 0, got {args.step_timeout}")
    setup_logging()
    curriculum = load_curriculum(args.curriculum, args.episodes, args.user_episodes)
    user = load_user(args.demos)
    session = SessionConfig.from_env(connect=tuple(args.connect.split(",")) if args.connect else None)
    if args.link == "peer":
        session = with_peer_link(session, peer_socket(args.robot, session.connect[0]), serve=False)
    profile = PACES[args.pace][SERVICE]
    wait = dataclasses.replace(
        profile,
        spin=profile.spin if args.spin is None else args.spin,
        lead=profile.lead if args.lead is None else args.lead,
    )
    outbox = Outbox(args.state_dir / f"outbox-{args.robot}.log" if args.state_dir else None)
    with ServiceRuntime(SERVICE, args.robot, session) as rt:
        inbox = Inbox(rt, args.receive, wait)
        recorder = TrajectoryRecorder(args.record, args.robot) if args.record else None
        service = AgentService(rt, args.robot, curriculum, user, inbox, args.step_timeout, outbox, args.sync, recorder)
        if outbox.pending:
            rt.log.info("%d trajectories from before the restart await the learner's receipt", len(outbox.pending))
        if args.state_dir is not None:
            saved = ProgressFile(args.state_dir, args.robot, curriculum)
            progress = saved.load()
            if progress is not None:
                service.runner.resume(progress)
                rt.log.info("resuming run %s at step %d (episode %d, seq %d)", progress.run,
                            progress.units_done, progress.episode, progress.seq)  # fmt: skip
            service.runner.on_progress = saved.save
        status = service.run()
        while status == 0 and args.wait and not rt.stopping:
            rt.stop_event.wait(0.2)
    outbox.close()
    if recorder is not None:
        recorder.close()
    return status


if __name__ == "__main__":
    raise SystemExit(run_command(main, "sarl agent"))
