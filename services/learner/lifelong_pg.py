"""What PG-ELLA and LPG-FTW share: the session loop over incoming trajectories and the state it keeps.

Both lifelong learners take, per task, trajectories in sessions of `pg.batch_size`: a user episode (the
paper's π_u schedule) is cloned into the task's θ, a learned one joins the task's session (with base =
pgpe, its z joins the task's perturbations; with base = cma-es, its z joins the generation of the task's
search, and a session is one generation, λ episodes), and a full session becomes one step of the learner's own
(`_session`). Both keep per task σ, the session in progress, the user's cloning statistics, the number of
steps taken, the descriptor the trajectories carried, and PGPE's perturbations; they differ in the model
those steps feed (PG-ELLA's L from every α, `pg_ella.py`; LPG-FTW's L that later tasks search in,
`lpg_ftw.py`). One level of subclassing, as `GaussianPGLearner` for REINFORCE and eNAC.

A subclass gives `name`, `_session(task, batch)`, `_clone(task, α)` (a user episode's least-squares θ as
the task's policy) and, for base = pgpe, `_search_size(task)`; it may act on a learned trajectory before it
is observed (`_before_learned`, where LPG-FTW folds the task it leaves). Checkpoints keep the array and
meta names these learners used before the base existed, so older checkpoints load.
"""

from __future__ import annotations

from dataclasses import asdict
from typing import Any, ClassVar

import numpy as np

from schemas.messages import Trajectory
from services.learner import enac, reinforce
from services.learner import persistence as ps
from services.learner.cma_es import Searches
from services.learner.descriptors import DESCRIPTOR_LENGTH, checked_descriptor
from services.learner.gaussian_pg import Batch, consume_continuous
from services.learner.pgpe import Perturbations
from services.learner.reinforce import discounted_return
from services.policies import CloningStats

#: The action-noise base learners: the single-task step a session becomes.
BASE_LEARNERS = {"reinforce": reinforce.update, "enac": enac.update}


class LifelongPGLearner:
    """The session loop of a lifelong PG learner over a config with a `pg` (PGConfig) and a `base`."""

    name: ClassVar[str]
    on_policy: ClassVar[bool] = True  # its base learners' steps are on-policy (core.py)

    def __init__(self, config: Any):
        self.config = config
        self.sigma: dict[int, np.ndarray] = {}
        self.sessions: dict[int, Batch] = {}
        self.user_data: dict[int, CloningStats] = {}
        self.updates: dict[int, int] = {}  # base-learner steps per task (the step rule's k)
        self.descriptors: dict[int, np.ndarray] = {}  # m_t, from the task's trajectories
        self.perturbations = Perturbations.of(config.pg)  # base = pgpe: each session's z
        self.searches = Searches(config.pg)  # base = cma-es: each task's search, its generation the session

    @property
    def feature_map(self):
        return self.config.pg.feature_map

    # -------------------------------------------------------------------------- the subclass's part

    def _session(self, task: int, batch: Batch) -> None:
        raise NotImplementedError

    def _clone(self, task: int, alpha: np.ndarray) -> None:
        """Make `alpha` (d,), the user's cloned policy, the task's policy."""
        raise NotImplementedError

    def _search_size(self, task: int) -> int:
        """With base = pgpe: the number of directions the task's parameter search draws."""
        raise NotImplementedError

    def _search_mean(self, task: int) -> tuple[np.ndarray, np.ndarray | str | None]:
        """With base = cma-es: what the task's episodes now explore around, the mean of its search, and its
        first variances (`Searches.generation`: "theta" for θ, None for a code)."""
        raise NotImplementedError

    def _before_learned(self, trajectory: Trajectory) -> list[int]:
        """Called with each learned continuous trajectory before it is observed; the tasks whose policy it
        changed (none by default)."""
        return []

    # -------------------------------------------------------------------------------- sessions

    def observe(
        self,
        task: int,
        inputs: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        from_user: bool = False,
        noise: np.ndarray | None = None,
    ) -> bool:
        """Take one episode (the policy's inputs (H+1, n_inputs); with base = pgpe its z); True when the
        task's published policy changed."""
        pg = self.config.pg
        if from_user:
            stats = self.user_data.setdefault(task, CloningStats(pg.features))
            stats.add(inputs[: len(rewards)], actions)
            self._clone(task, np.asarray(stats.theta(), dtype=np.float64).reshape(-1))
            self.perturbations.reset(task)
            return True
        complete = None
        if self.config.base == "pgpe":
            self.perturbations.add(task, noise, discounted_return(rewards, pg.gamma), self._search_size(task))
        elif self.config.base == "cma-es":  # a session is one generation of the task's search
            mean, variances = self._search_mean(task)
            complete = self.searches.add(task, mean, noise, discounted_return(rewards, pg.gamma), variances)
        session = self.sessions.setdefault(task, [])
        session.append((inputs, actions, rewards))
        if not (len(session) >= pg.batch_size if complete is None else complete):
            return self.config.base == "pgpe"  # the next episode runs the twin
        self.sessions[task] = []
        self._session(task, session)
        return True

    def consume(self, trajectory: Trajectory) -> list[int]:
        """The learner interface: a trajectory's descriptor (the first its task brings) kept, then its
        episode observed; the tasks whose policy changed."""
        if trajectory.task_descriptor and trajectory.task_index not in self.descriptors:
            self.descriptors[trajectory.task_index] = checked_descriptor(trajectory.task_descriptor, DESCRIPTOR_LENGTH)
        changed = []
        if trajectory.mode == "continuous" and trajectory.policy_source == "learned":
            changed = self._before_learned(trajectory)
        explores_theta = self.config.base in ("pgpe", "cma-es")  # its episodes carry their z
        observed = consume_continuous(self.observe, trajectory, self.feature_map, explores_theta)
        return sorted(set(changed) | set(observed))

    def buffered_steps(self) -> int:
        """Steps held in sessions not yet stepped on, over every task (the core bounds it)."""
        return sum(len(rewards) for session in self.sessions.values() for _, _, rewards in session)

    # -------------------------------------------------------------------------------- state

    def _shared_state(self) -> tuple[dict, dict[str, np.ndarray]]:
        """(meta, arrays) of what the base keeps; a subclass's `state_dict` adds its own to both."""
        arrays = {
            **ps.pack_task_arrays("sigma", self.sigma),
            **ps.pack_episode_lists("session", self.sessions),
            **ps.pack_cloning(self.user_data),
            **ps.pack_task_arrays("descriptor", self.descriptors),
            **self.perturbations.state("pgpe"),
        }
        meta = {"config": asdict(self.config), "updates": {str(t): n for t, n in self.updates.items()}}
        if self.searches.generations:  # (absent otherwise: checkpoints without a search stay as they were)
            meta["cma"], searches = self.searches.state()
            arrays.update(searches)
        return meta, arrays

    def _restore_shared(self, meta: dict, arrays: dict[str, np.ndarray]) -> None:
        self.sigma = ps.unpack_task_arrays("sigma", arrays)
        self.sessions = ps.unpack_episode_lists("session", arrays, 3)
        self.user_data = ps.unpack_cloning(arrays, self.config.pg.features)
        self.updates = {int(t): n for t, n in meta["updates"].items()}
        self.descriptors = ps.unpack_task_arrays("descriptor", arrays)  # none in a checkpoint from before them
        self.perturbations = Perturbations.of(self.config.pg, arrays)
        self.searches = Searches.from_state(self.config.pg, meta.get("cma", {}), arrays)
