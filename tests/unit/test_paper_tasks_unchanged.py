"""Nothing earlier changes: on the paper's five tasks, with every task factor off, episodes are bit-equal to
the ones recorded before the task factors existed (tests/data/paper_episodes.npz, made by `record()` on the
code of commit a44aca7). The recording holds every StepResult's pose, reading, reward and end of 2 seeded
episodes per task and mode (θ_u's Gaussian policy; a scripted discrete driver), terrain and obstacles too."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from schemas.messages import Action, ResetRequest, StepResult
from services.environment.config import EnvConfig
from services.environment.core import RescueEnvCore
from services.environment.lockstep import LockstepEnv
from services.policies import THETA_USER, GaussianLinearPolicy
from services.world_control.tasks import TaskCatalog

REFERENCE = Path(__file__).resolve().parents[1] / "data" / "paper_episodes.npz"


def _row(r: StepResult) -> list[float]:
    o = r.observation
    return [r.step, o.d, o.omega_deg, o.beta_deg, o.zeta_deg, o.d_bin, o.omega_bin, o.pose.x, o.pose.y, o.pose.yaw,
            o.target.x, o.target.y, r.reward, r.terminated, r.truncated, r.success, r.applied_linear,
            r.applied_angular, r.sim_time, r.distance_driven]  # fmt: skip


def _discrete_action(r: StepResult) -> int:
    b = r.observation.omega_bin
    return 0 if b in (0, 1, 29) else (1 if b < 15 else 2)


def record() -> dict[str, np.ndarray]:
    """Every episode's rows, by name: task index, layout, mode, episode."""
    out = {}
    env = LockstepEnv(RescueEnvCore(EnvConfig()), "tb0")
    try:
        for terrain, obstacles in (("none", "none"), ("sand_carpet", "walls")):
            catalog = TaskCatalog(seed=0, terrain=terrain, obstacles=obstacles)
            for index in range(1, 6):
                env.set_task(catalog.get(index))
                for mode in ("continuous", "discrete"):
                    for episode in range(2):
                        policy, rng = GaussianLinearPolicy(THETA_USER), np.random.default_rng(episode)
                        r = env.reset(
                            ResetRequest(
                                episode=episode,
                                seed=100 + episode,
                                mode=mode,
                                max_steps=60 if mode == "continuous" else 25,
                            )
                        )
                        rows = [_row(r)]
                        while not (r.terminated or r.truncated):
                            if mode == "continuous":
                                c = policy.act(r.observation, rng)
                                a = Action(episode=episode, step=r.step, linear=c.linear, angular=c.angular)
                            else:
                                a = Action(episode=episode, step=r.step, discrete=_discrete_action(r))
                            r = env.step(a)
                            rows.append(_row(r))
                        out[f"{index}/{terrain}+{obstacles}/{mode}/{episode}"] = np.array(rows, dtype=np.float64)
    finally:
        env.core.close()
    return out


def test_with_every_factor_off_the_paper_tasks_run_bit_for_bit_as_before():
    reference = np.load(REFERENCE)
    now = record()
    assert sorted(now) == sorted(reference.files)
    for name in reference.files:
        np.testing.assert_array_equal(now[name], reference[name], err_msg=name)


if __name__ == "__main__":  # the recording was made once, so: python -m tests.unit.test_paper_tasks_unchanged
    REFERENCE.parent.mkdir(exist_ok=True)
    np.savez_compressed(REFERENCE, **record())
