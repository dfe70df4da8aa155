"""The friction study's chains run as they did before the two studies shared one chain loop: two short
chains of the friction study (PG-ELLA on REINFORCE, naive transfer's mean on eNAC, tasks 3 and 7 of the
`skid` catalog) are equal to a recording (tests/data/friction_chains.npz, made by `record()` run on the
code of commit 4167166, the last with a chain loop of the friction study's own): every evaluation's success
and return, each task's final θ and PG-ELLA's θ = L s evaluations when its task ended and after the last.
As in test_family_episodes_unchanged.py, the PG-ELLA chain goes through LAPACK: its success rates are
exact, the rest within a relative 1e-9.

Regenerate only on purpose: python -m tests.unit.test_friction_chains_unchanged
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

REFERENCE = Path(__file__).resolve().parents[1] / "data" / "friction_chains.npz"
CHAINS = (("pg-ella", "reinforce"), ("mean", "enac"))
TASKS = (3, 7)


def _arrays(result: dict, update: str, final: list[dict]) -> np.ndarray:
    """Per task: its curve's success rates and returns, its θ, then its model's evaluation (NaN without);
    last, the re-evaluations after the chain (NaN without)."""
    rows = []
    for t in result["tasks"]:
        rows.append([e["success_rate"] for e in t["curve"]] + [e["mean_return"] for e in t["curve"]])
        rows.append(list(np.ravel(t["theta"])))
        model = t.get(update)
        rows.append([model["success_rate"], model["mean_return"]] if model else [np.nan, np.nan])
    rows.append([f["success_rate"] for f in final] or [np.nan])
    width = max(len(x) for x in rows)
    return np.array([x + [np.nan] * (width - len(x)) for x in rows], dtype=np.float64)


def record() -> dict[str, np.ndarray]:
    from sarl.experiments.chains import ChainJob, run_chain

    out = {}
    for method, base in CHAINS:
        r = run_chain(ChainJob(method, base, 1, TASKS, budget=4, eval_every=2, n_eval=2, study="friction"))
        out[f"{method}/{base}"] = _arrays(r, "update", [f for f in r["final"] if "theta" in f])
    return out


def test_friction_chains_run_as_recorded():
    reference, now = np.load(REFERENCE), record()
    assert sorted(now) == sorted(reference.files)
    np.testing.assert_array_equal(now["mean/enac"], reference["mean/enac"], err_msg="mean/enac")
    got, want = now["pg-ella/reinforce"], reference["pg-ella/reinforce"]
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12, err_msg="pg-ella/reinforce")
    for i in range(0, len(want) - 1, 3):  # each task's curve: its success rates exact
        curve = np.count_nonzero(~np.isnan(want[i])) // 2
        np.testing.assert_array_equal(got[i, :curve], want[i, :curve], err_msg="pg-ella success")


if __name__ == "__main__":  # recorded once, on purpose: python -m tests.unit.test_friction_chains_unchanged
    REFERENCE.parent.mkdir(exist_ok=True)
    np.savez_compressed(REFERENCE, **record())
