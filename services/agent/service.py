"""The agent service (keys: `agent` in schemas/topology.toml): `runner.AgentRunner`, the episode loop the
in-process runs use, over `link.RemoteEnv`, acting with the policies of `policy_cache.py` and sending through
`delivery.py` (outbox, receipts, resends). This shell declares the keys, decodes and hands on."""

from __future__ import annotations

import threading
import time

import zenoh

from schemas import keys
from schemas.codec import encode
from schemas.messages import PolicyParams, PolicyQuery, TaskRequest, TaskSpec, Trajectory, TrajectoryAck
from services.agent.curriculum import Curriculum, UserPolicies
from services.agent.delivery import RESEND_PERIOD, Delivery
from services.agent.outbox import Outbox
from services.agent.policy_cache import PolicyCache
from services.agent.remote_env import RemoteEnv
from services.agent.rollout import StopRequested, episode_metrics
from services.agent.runner import AgentRunner, NoProgress, RunHooks, episode_start
from services.agent.trajectory_recorder import TrajectoryRecorder
from services.inbox import Inbox
from services.queries import QueryError, ask_again
from services.runtime import ServiceRuntime

SERVICE = "agent"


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
        self.rt, self.robot, self.sync, self.recorder = rt, robot, sync, recorder
        self.task_spec: TaskSpec | None = None  # the task in force, for the recording
        self.drain_timeout = 10.0  # s the agent waits at its curriculum's end for the last receipts
        self.select_patience = max(5.0, 4 * step_timeout)  # s to keep asking world_control to apply a task
        self.policies = PolicyCache(self._ask_policy, rt.count_drop, lambda: rt.stopping, rt.stop_event.wait, rt.log)
        block = zenoh.CongestionControl.BLOCK
        self._metrics_pub = rt.publisher(keys.agent_metrics(robot), congestion_control=block)
        trajectories = rt.publisher(keys.agent_trajectory(robot), congestion_control=block)
        self.delivery = Delivery(robot, outbox or Outbox(), trajectories.put, lambda: rt.stopping, rt.log)
        self.env = env = RemoteEnv(rt, robot, inbox, step_timeout=step_timeout, reset_timeout=2 * step_timeout)
        self.runner = AgentRunner(env, curriculum, self, self.select_task, robot, user, stop=lambda: rt.stopping,
                                  hooks=RunHooks(on_task=self._on_task, on_evaluation=self.publish_evaluation,
                                                 on_lost=lambda n, why: rt.log.warning(
                                                     "episode %d abandoned, not sent: %s", n, why)))  # fmt: skip
        rt.subscribe(keys.LEARNER_POLICY_ALL, self._on_policy)
        rt.subscribe(keys.learner_ack(robot), self._on_ack)
        rt.watch_token(keys.alive("learner", "0"), self._on_learner)
        threading.Thread(target=self._resend_loop, name="resend", daemon=True).start()
        rt.figures = lambda: {"episodes": self.runner.episode, "trajectories_sent": self.runner.seq,
                              "episodes_abandoned": self.runner.lost, "resent": self.delivery.outbox.resent,
                              "awaiting_receipt": len(self.delivery.outbox.pending),
                              "learner_busy": self.delivery.busy}  # fmt: skip

    # ---------------------------------------------------------- callbacks: decode, hand on

    def _on_policy(self, sample) -> None:
        params = self.rt.decode_or_drop(PolicyParams, sample.payload, "learner/policy")
        if params is not None:
            self.policies.offer(params)

    def _on_ack(self, sample) -> None:
        ack = self.rt.decode_or_drop(TrajectoryAck, sample.payload, "learner/ack")
        wrong = None if ack is None else self.delivery.receipt(ack)
        if wrong:
            self.rt.count_drop("learner/ack", wrong)

    def _on_learner(self, alive: bool) -> None:
        due = self.delivery.learner(alive)
        if due:
            self.rt.log.info("learner up: resending %d unacknowledged trajectories", due)

    def _resend_loop(self) -> None:
        while not self.rt.stop_event.wait(RESEND_PERIOD):
            with self.rt.guard("resend"):
                self.delivery.resend_due(time.monotonic())

    def _on_task(self, index: int, spec: TaskSpec) -> None:
        self.task_spec = spec
        self.rt.log.info("task %d: %s", index, spec.name)

    # ------------------------------------------ the runner's learner link and world (runner.py)

    def _descriptor(self, task: int) -> tuple[float, ...]:
        """The descriptor world_control sent with `task` (empty if none, or for another task)."""
        spec = self.task_spec
        return spec.descriptor if spec is not None and spec.index == task else ()

    def _ask_policy(self, task: int, timeout: float) -> PolicyParams:
        descriptor = self._descriptor(task)  # lets a lifelong learner start a task it never met from it
        request = PolicyQuery(descriptor=descriptor) if descriptor else None
        return self.rt.query(keys.learner_policy_query(task), request, PolicyParams, timeout)

    def policy(self, task: int) -> PolicyParams | None:
        if not self.sync:
            return self.policies.get(task)
        self.delivery.wait_receipted()  # --sync: the policy after every update before it (docs/reliability.md)
        return self.policies.synced(task)

    def evaluation_policy(self, task: int) -> PolicyParams | None:
        return self.policy(task) if self.sync else self.policies.fresh(task)

    def send(self, traj: Trajectory) -> None:
        """Into the outbox and out, with the task's descriptor and the episode's metrics (and into the
        recording, if one is kept)."""
        descriptor = self._descriptor(traj.task_index)
        if descriptor:
            traj = traj.model_copy(update={"task_descriptor": descriptor})
        self.delivery.send(traj)
        if traj.check is not None:  # a check's metrics went out as an evaluation's; a fold rollout has none
            return
        self._metrics_pub.put(encode(episode_metrics(traj)))
        if self.recorder is not None and self.task_spec is not None:  # (`runner.trained` moves on after this)
            _, start_seed = episode_start(self.runner.curriculum.seed, self.robot, self.runner.trained)
            self.recorder.add(traj, self.task_spec, start_seed)

    def publish_evaluation(self, traj: Trajectory, phase: str) -> None:
        """An evaluation episode: its metrics (a check goes to the learner too, tagged: `AgentRunner._tell`)."""
        self._metrics_pub.put(encode(episode_metrics(traj, phase)))

    def select_task(self, index: int) -> TaskSpec:
        """Apply task `index` through world_control, asking again for `select_patience` s while it or the
        environment does not answer (a restart takes a second or two); a refusal is raised at once. The
        episodes' resets name the task applied, so an environment that restarts on its default since
        refuses them and the runner applies the task again (docs/reliability.md)."""
        request = TaskRequest(index=index, robot=self.robot)
        ask = lambda _left: self.rt.query(keys.world_task(self.robot), request, TaskSpec, 15.0)  # noqa: E731
        warn = lambda exc: self.rt.log.warning("task %d: %s; asking again", index, exc)  # noqa: E731
        try:
            stopping = lambda: self.rt.stopping  # noqa: E731
            spec = ask_again(ask, self.select_patience, stopping, self.rt.stop_event.wait, on_retry=warn)
            self.env.task_digest = spec.digest()
            return spec
        except QueryError:
            if self.rt.stopping:  # a stop while it asked (a SIGTERM to a stopped agent): a stop, not a failure
                raise StopRequested(f"stopped while asking for task {index}") from None
            raise

    # ----------------------------------------------------------------------------------- run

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
        left = self.delivery.drain(self.drain_timeout)
        if left:
            kept = "; kept on disk" if self.delivery.outbox.log else ""
            self.rt.log.warning("%d trajectories still unacknowledged at the end%s", left, kept)
        return status
