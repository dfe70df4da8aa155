"""The agent service: runs the curriculum, acts, ships trajectories, applies the learner's policies.

Key expressions (robot r):
- queries ``sarl/world/task`` (select task i for r), ``sarl/r/env/reset``, ``sarl/learner/policy/*/<task>``
- publishes ``sarl/r/env/action``, ``sarl/r/agent/trajectory``, ``sarl/r/agent/metrics``
- subscribes ``sarl/r/env/state``, ``sarl/learner/policy/**``

Per episode: reset (query) -> loop {choose action, publish Action(episode, step), wait for the matching
StepResult} -> publish the Trajectory (per-robot seq 0, 1, 2, ...) and the EpisodeMetrics.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from schemas import keys
from schemas.codec import encode
from schemas.messages import Action, PolicyParams, ResetRequest, StepResult, TaskRequest, TaskSpec
from services.agent.curriculum import Curriculum, Stage, lifelong_paper_curriculum, make_actor
from services.agent.recording import TrajectoryBuilder
from services.learner.features import THETA_USER
from services.learner.q_learning import DemonstrationPolicy
from services.runtime import QueryError, ServiceRuntime, query, setup_logging
from services.session import SessionConfig

SERVICE = "agent"


def declared_keys(robot: str) -> dict[str, list[str]]:
    return {
        "publishes": [keys.env_action(robot), keys.agent_trajectory(robot), keys.agent_metrics(robot)],
        "subscribes": [keys.env_state(robot), keys.LEARNER_POLICY_ALL],
        "queryables": [],
        "queries": [keys.WORLD_TASK, keys.env_reset(robot), keys.LEARNER_POLICY_ALL],
    }


class AgentService:
    def __init__(
        self,
        rt: ServiceRuntime,
        robot: str,
        curriculum: Curriculum,
        user: DemonstrationPolicy | None = None,
        step_timeout: float = 5.0,
        user_theta: np.ndarray | None = None,
    ):
        self.rt, self.robot, self.curriculum, self.user = rt, robot, curriculum, user
        self.user_theta = THETA_USER if user_theta is None else user_theta  # π_u of the PG learners
        self.step_timeout = step_timeout
        self.rng = np.random.default_rng(curriculum.seed)
        self.results: queue.Queue[StepResult] = queue.Queue()
        self.policies: dict[int, PolicyParams] = {}
        self._lock = threading.Lock()
        self.seq = 0
        self.episode = 0
        self.steps_done = 0
        # Names this run: sequence numbers restart at 0 when a restarted agent starts a new one.
        self.run_id = f"{os.getpid()}-{time.time_ns()}"
        self._action_pub = rt.publisher(keys.env_action(robot), express=True)
        self._traj_pub = rt.publisher(keys.agent_trajectory(robot), congestion_control=zenoh.CongestionControl.BLOCK)
        self._metrics_pub = rt.publisher(keys.agent_metrics(robot), congestion_control=zenoh.CongestionControl.BLOCK)
        rt.subscribe(keys.env_state(robot), self._on_state)
        rt.subscribe(keys.LEARNER_POLICY_ALL, self._on_policy)

    # ---------------------------------------------------------------------------------- callbacks

    def _on_state(self, sample) -> None:
        result = self.rt.decode_or_drop(StepResult, sample.payload.to_bytes(), "env/state")
        if result is not None:
            self.results.put(result)

    def _on_policy(self, sample) -> None:
        params = self.rt.decode_or_drop(PolicyParams, sample.payload.to_bytes(), "learner/policy")
        if params is not None:
            with self._lock:
                old = self.policies.get(params.task_index)
                if old is None or params.version >= old.version:
                    self.policies[params.task_index] = params

    # ------------------------------------------------------------------------------------- policy

    def policy_for(self, task: int) -> PolicyParams | None:
        with self._lock:
            params = self.policies.get(task)
        if params is not None:
            return params
        assert self.rt.session is not None
        try:  # nothing published for this task yet: ask the learner once
            params = query(self.rt.session, keys.learner_policy_query(task), None, PolicyParams, 1.0)
        except QueryError:
            return None
        with self._lock:
            self.policies.setdefault(task, params)
        return params

    # ------------------------------------------------------------------------------------ episodes

    def select_task(self, index: int) -> TaskSpec:
        assert self.rt.session is not None
        return query(self.rt.session, keys.WORLD_TASK, TaskRequest(index=index, robot=self.robot), TaskSpec, 15.0)

    def run_episode(self, task: int, stage: Stage, episode_on_task: int) -> bool:
        """One episode; returns False if the run should stop."""
        params = self.policy_for(task)
        actor, source = make_actor(
            params, stage, episode_on_task, self.curriculum.default_algorithm, self.rng, self.user, self.user_theta
        )
        algorithm = params.algorithm if params is not None else None
        version = params.version if params is not None else -1
        assert self.rt.session is not None
        seed = int(self.rng.integers(2**62))
        first = query(
            self.rt.session,
            keys.env_reset(self.robot),
            ResetRequest(
                robot=self.robot, episode=self.episode, seed=seed, mode=actor.mode, max_steps=self.curriculum.max_steps
            ),
            StepResult,
            10.0,
        )
        builder = TrajectoryBuilder(first)
        while not builder.done:
            if self.rt.stopping:
                return False
            linear, angular, index = actor.act(builder.last)
            step = builder.last.step
            self._action_pub.put(
                encode(
                    Action(
                        robot=self.robot,
                        episode=self.episode,
                        step=step,
                        linear=linear,
                        angular=angular,
                        discrete=index,
                    )
                )
            )
            result = self._wait_result(step + 1)
            if result is None:
                self.rt.log.error(
                    "no StepResult for episode %d step %d within %.1f s", self.episode, step + 1, self.step_timeout
                )
                return False
            builder.add((linear, angular), index, result)
        traj = builder.trajectory(
            self.robot, self.episode, self.seq, task, actor.mode, source, algorithm, version, self.run_id
        )
        self._traj_pub.put(encode(traj))
        self._metrics_pub.put(encode(builder.metrics(self.robot, self.episode, task, algorithm, source, version)))
        self.seq += 1
        self.episode += 1
        self.steps_done += traj.horizon
        return True

    def _wait_result(self, step: int) -> StepResult | None:
        while True:
            try:
                result = self.results.get(timeout=self.step_timeout)
            except queue.Empty:
                return None
            if result.episode == self.episode and result.step == step:
                return result
            if result.step != 0:  # step 0 is the reset's result, already had as the query reply
                self.rt.dropped["unexpected state"] += 1  # an older episode's or a duplicate

    def run(self) -> int:
        """Run the whole curriculum; returns the number of episodes done."""
        self.rt.announce()
        for stage in self.curriculum.stages:
            for task in stage.tasks:
                spec = self.select_task(task)
                self.rt.log.info("task %d: %s", task, spec.name)
                for k in range(stage.episodes_per_task):
                    if self.rt.stopping or not self.run_episode(task, stage, k):
                        return self.episode
        self.rt.log.info("curriculum done: %d episodes, %d trajectories sent", self.episode, self.seq)
        return self.episode


def load_curriculum(path: Path | None, episodes: int | None, user_episodes: int | None) -> Curriculum:
    if path is not None:
        try:
            return Curriculum.model_validate(json.loads(Path(path).read_text()))
        except (OSError, ValueError) as exc:
            raise SystemExit(f"bad curriculum {path}: {exc}") from exc
    return lifelong_paper_curriculum(episodes or 30, 10 if user_episodes is None else user_episodes)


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
    args = parser.parse_args(argv)
    setup_logging()
    curriculum = load_curriculum(args.curriculum, args.episodes, args.user_episodes)
    user, user_theta = None, None
    if args.demos:
        from services.learner.demonstrations import load_demonstrations, pg_pairs
        from services.learner.reinforce import fit_to_demonstrations

        demos = load_demonstrations(args.demos)
        user = DemonstrationPolicy()
        for d in demos:
            user.add(d.discrete_states, d.action_indices)
        states, twists = pg_pairs(demos)
        if len(states) >= 10:  # the PG user policy θ_u, cloned from the same demonstrations
            user_theta = fit_to_demonstrations(states, twists)
    session = SessionConfig.from_env(connect=tuple(args.connect.split(",")) if args.connect else None)
    with ServiceRuntime(SERVICE, args.robot, session) as rt:
        AgentService(rt, args.robot, curriculum, user, user_theta=user_theta).run()
        while args.wait and not rt.stopping:
            rt.stop_event.wait(0.2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
