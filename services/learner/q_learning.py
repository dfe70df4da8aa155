"""Tabular Q-learning with the paper's exploration scheme (§2.1).

| symbol | meaning                                                                  |
|--------|--------------------------------------------------------------------------|
| s      | discrete state: ([d], [ω]/12) ("2d") or ([d], [β]/12, [ζ]/12) ("3d")       |
| a      | 0 Forward, 1 Left, 2 Right                                               |
| Q      | one table (n_states, 3) per task, zeros at start                         |
| α, γ   | learning rate 0.1, discount 0.9                                          |
| p, q   | probability of a random action, of the user policy's action             |

Acting (`services.policies.PQMixPolicy`, run by the agent): with probability p a uniformly random action,
with probability q the user policy π_u's action, else argmax_a Q(s, a). Every `decay_every` episodes p and
q are multiplied by `decay` (paper: "decrease by 1% every 1,000 episodes", i.e. decay 0.99); the learner
publishes the current p and q with each table.

Update, per transition (s, a, r, s') of an episode:

    δ = r + γ max_a' Q(s', a') [0 if s' terminal] - Q(s, a)      (eq. Q1)
    Q(s, a) += α δ                                              (eq. Q2)
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import ClassVar

import numpy as np

from schemas.messages import PolicyParams, Trajectory
from services.policies import Q_ACTIONS, q_rows, state_columns, state_shape


@dataclass(frozen=True)
class QConfig:
    kind: str = "2d"
    distance_bins: int = 8
    alpha: float = 0.1
    gamma: float = 0.9
    p_random: float = 0.2
    q_user: float = 0.65
    decay: float = 0.99
    decay_every: int = 1000

    def __post_init__(self) -> None:
        state_columns(self.kind)
        for name in ("alpha", "gamma", "p_random", "q_user", "decay"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if self.p_random + self.q_user > 1.0:
            raise ValueError("p_random + q_user must not exceed 1")
        if self.decay_every < 1:
            raise ValueError("decay_every must be >= 1")
        if self.distance_bins < 2:
            raise ValueError("distance_bins must be >= 2")


class QLearning:
    """One Q table per task (the tasks differ in dynamics); p and q decay over all episodes."""

    name: ClassVar[str] = "q-learning"

    def __init__(self, config: QConfig | None = None):
        self.config = config or QConfig()
        self.tables: dict[int, np.ndarray] = {}
        self.episodes = 0
        self.p, self.q = self.config.p_random, self.config.q_user

    def table(self, task: int) -> np.ndarray:
        if task not in self.tables:
            shape = state_shape(self.config.kind, self.config.distance_bins)
            self.tables[task] = np.zeros((int(np.prod(shape)), Q_ACTIONS))
        return self.tables[task]

    def observe(
        self, task: int, discrete_states: np.ndarray, action_indices: np.ndarray, rewards: np.ndarray, terminated: bool
    ) -> None:
        """Q-update every transition of one episode (eqs. Q1-Q2) and advance the p/q decay.

        discrete_states: (H+1, 4) full bins; action_indices: (H,) in 0..2; rewards: (H,)."""
        Q, c = self.table(task), self.config
        rows = q_rows(discrete_states, c.kind, c.distance_bins)
        for h, (a, r) in enumerate(zip(action_indices, rewards, strict=True)):
            last = h == len(rewards) - 1
            bootstrap = 0.0 if (last and terminated) else c.gamma * Q[rows[h + 1]].max()
            td_error = r + bootstrap - Q[rows[h], a]  # eq. Q1
            Q[rows[h], a] += c.alpha * td_error  # eq. Q2
        self.episodes += 1
        if self.episodes % c.decay_every == 0:
            self.p, self.q = self.p * c.decay, self.q * c.decay

    # ------------------------------------------------------------------ the learner interface

    def consume(self, trajectory: Trajectory) -> list[int]:
        """Learn from a discrete (F/L/R) episode; continuous ones carry no F/L/R actions to learn from."""
        if trajectory.mode != "discrete":
            return []
        t = trajectory
        self.observe(t.task_index, t.discrete_states, t.action_indices, t.rewards, t.terminated)
        return [t.task_index]

    def policy_params(self, task: int, version: int) -> PolicyParams:
        return PolicyParams(
            algorithm=self.name,
            task_index=task,
            version=version,
            q_table=self.table(task),
            state_kind=self.config.kind,  # type: ignore[arg-type]
            p_random=self.p,
            q_user=self.q,
        )

    def known_tasks(self) -> list[int]:
        return sorted(self.tables)

    def adopt(self, params: PolicyParams) -> bool:
        """Start a task from another learner's policy: only a Q table of this state space fits."""
        if params.q_table is None or params.state_kind != self.config.kind:
            return False
        if params.q_table.shape != self.table(params.task_index).shape:
            return False
        self.tables[params.task_index] = np.array(params.q_table)
        return True

    def state_dict(self) -> tuple[dict, dict[str, np.ndarray]]:
        meta = {"config": asdict(self.config), "episodes": self.episodes, "p": self.p, "q": self.q}
        return meta, {f"table/{t}": v for t, v in self.tables.items()}

    @classmethod
    def from_state(cls, meta: dict, arrays: dict[str, np.ndarray]) -> QLearning:
        learner = cls(QConfig(**meta["config"]))
        learner.episodes, learner.p, learner.q = meta["episodes"], meta["p"], meta["q"]
        for name, table in arrays.items():
            task = int(name.removeprefix("table/"))
            if table.shape != learner.table(task).shape:
                raise ValueError(f"{name} has shape {table.shape}, expected {learner.table(task).shape}")
            learner.tables[task] = table.copy()
        return learner
