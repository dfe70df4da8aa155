"""The scripted demo of the foundation: one episode per paper task under a proportional controller.

The controller is the one the design notes probed: v_l = 0.8 d, v_ω = 2 ω (ω in radians), clipped to
±1.5 by the environment. Same seed for every task, so the start and target are the same and only the
ground differs. Each episode is one `rollout` on the in-process `LockstepEnv`.
"""

from __future__ import annotations

from dataclasses import dataclass

#: The seed of the start and target draw, the same for every task.
SEED = 7


@dataclass(frozen=True)
class ScriptedResult:
    task_index: int
    mu: tuple[float, float]
    steps: int
    distance_driven: float
    final_d: float
    final_omega_deg: float
    reached: bool
    total_reward: float


def run_scripted(seed: int = SEED) -> list[ScriptedResult]:
    import numpy as np  # the simulator is loaded only when the demo runs, not when the command line is built

    from services.agent.rollout import EpisodeTag, rollout
    from services.environment.core import RescueEnvCore
    from services.environment.lockstep import LockstepEnv
    from services.policies import ProportionalController
    from services.world_control.tasks import PAPER_FRICTIONS, paper_task

    env = LockstepEnv(RescueEnvCore(), "tb0")
    controller = ProportionalController(k_d=0.8, k_omega=2.0)
    results = []
    try:
        for index, mu in PAPER_FRICTIONS.items():
            env.set_task(paper_task(index))
            t = rollout(env, controller, np.random.default_rng(0), EpisodeTag(task=index), seed)
            results.append(
                ScriptedResult(
                    index,
                    mu,
                    t.horizon,
                    t.distance_driven,
                    float(t.states[-1, 0]),
                    float(t.states[-1, 1]),
                    t.success,
                    float(t.rewards.sum()),
                )
            )
    finally:
        env.core.close()
    return results
