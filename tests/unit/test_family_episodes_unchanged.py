"""Nothing changes the family's episodes or the study's chains by accident: on four rescue tasks (every
task factor on: worn wheels, bearing offsets, latency, payloads, noisy and dropping readings, time limits),
seeded episodes of the rich-feature policies (θ_u with action noise, the family report's θ*_t, a PGPE draw
around it) and two short family chains (scratch and PG-ELLA on PGPE, the study's protocol) are bit-equal to
a recording (tests/data/family_episodes.npz, made by `record()` on the code of commit 2b4883a, which ran
the first chains of the family study). A resumed study mixes chains run by different commits, and a
cheaper control step must keep trajectories bit-equal (issue 23): this is the check of both.

The episodes and the scratch chain are compared bit for bit. PG-ELLA's chain runs through LAPACK (its
Hessian solves and codes), whose last bits depend on the numpy build installed: under numpy 2.4.6 its
returns and θ differ from the recording's by up to 8e-12 (relative 5e-11), its success rates not at all. So
that chain's success rates are exact and the rest within a relative 1e-9 (docs/lifelong.md, "The study
on the family").

Regenerate only on purpose: python -m tests.unit.test_family_episodes_unchanged
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sarl.experiments.chains import ChainJob, family_task, run_chain
from sarl.experiments.lifelong_family import family_report
from sarl.in_process import make_env
from services.agent.rollout import EpisodeTag, rollout
from services.environment.config import EnvConfig
from services.features import RICH
from services.policies import THETA_USER, GaussianLinearPolicy, ParameterExploringPolicy

REFERENCE = Path(__file__).resolve().parents[1] / "data" / "family_episodes.npz"
TASKS = (6, 13, 31, 47)  # offset −0.5 rad and a worn right wheel; a patch task; latency; the demo's unseen task


def _episode_rows(t) -> np.ndarray:
    """One row per step: state, readings, action (NaN after the last), reward (NaN at the start)."""
    actions = np.vstack([t.actions, np.full((1, 2), np.nan)])
    return np.column_stack([t.states, t.readings, actions, np.r_[np.nan, t.rewards]])


def _chain_arrays(job: ChainJob) -> np.ndarray:
    r = run_chain(job)
    rows = []
    for t in r["tasks"]:
        rows.append([e["success_rate"] for e in t["curve"]] + [e["mean_return"] for e in t["curve"]])
        rows.append(list(np.ravel(t["theta"])))
    rows.append([f["success_rate"] for f in r["final"]])
    width = max(len(x) for x in rows)
    return np.array([x + [np.nan] * (width - len(x)) for x in rows], dtype=np.float64)


def record() -> dict[str, np.ndarray]:
    stars, _ = family_report()
    out = {}
    env = make_env(family_task(TASKS[0]), EnvConfig(reward="exit"))
    try:
        for task in TASKS:
            spec = family_task(task)
            env.set_task(spec)
            theta = np.array(stars.get(task, RICH.embed(THETA_USER)))
            policies = {
                "user": GaussianLinearPolicy(RICH.embed(THETA_USER), features=RICH.name),
                "star": GaussianLinearPolicy(theta, features=RICH.name).deterministic(),
                "pgpe": ParameterExploringPolicy(GaussianLinearPolicy(theta, features=RICH.name), 0.1),
            }
            for name, policy in policies.items():
                rng = np.random.default_rng(np.random.SeedSequence([task, len(name)]))
                tag = EpisodeTag(episode=0, seq=0, task=task, source="learned", version=0)
                t = rollout(env, policy, rng, tag, 1000 + task)
                out[f"{task}/{name}"] = _episode_rows(t)
                if t.parameter_noise is not None:
                    out[f"{task}/{name}/z"] = np.asarray(t.parameter_noise, dtype=np.float64)
    finally:
        env.core.close()
    for method in ("scratch", "pg-ella"):
        job = ChainJob(method, "pgpe", 0, (13, 6), budget=4, eval_every=2, n_eval=2, k=1, pg={"batch_size": 2})
        out[f"chain/{method}"] = _chain_arrays(job)
    return out


def test_family_episodes_and_chains_run_bit_for_bit_as_recorded():
    reference = np.load(REFERENCE)
    now = record()
    assert sorted(now) == sorted(reference.files)
    for name in reference.files:
        if name != "chain/pg-ella":
            np.testing.assert_array_equal(now[name], reference[name], err_msg=name)
    now_rows, reference_rows = now["chain/pg-ella"], reference["chain/pg-ella"]
    np.testing.assert_allclose(now_rows, reference_rows, rtol=1e-9, atol=1e-12, err_msg="chain/pg-ella")
    for i in range(0, len(reference_rows) - 1, 2):  # per task: the curve's success rates, then its returns
        curve = np.count_nonzero(~np.isnan(reference_rows[i])) // 2
        np.testing.assert_array_equal(now_rows[i, :curve], reference_rows[i, :curve], err_msg="pg-ella success")
    np.testing.assert_array_equal(now_rows[-1], reference_rows[-1], err_msg="pg-ella final success")


if __name__ == "__main__":  # recorded once, on purpose: python -m tests.unit.test_family_episodes_unchanged
    REFERENCE.parent.mkdir(exist_ok=True)
    np.savez_compressed(REFERENCE, **record())
