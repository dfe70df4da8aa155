"""Every experiment of `sarl experiment NAME` by name (docs/experiments.md)."""

from __future__ import annotations

from sarl.experiments import NAMES, family_headroom, lifelong, pg_tables, q_figures, transfer_headroom, zero_shot
from sarl.experiments.runner import Experiment


def registry() -> dict[str, Experiment]:
    """name -> `runner.Experiment`, in the order `sarl experiment all` runs them."""
    experiments = (
        q_figures.USER_POLICY,
        q_figures.STATE_SIZE,
        pg_tables.LEARNING_RATES,
        pg_tables.VS_USER,
        transfer_headroom.HEADROOM,
        family_headroom.EXPERIMENT,
        zero_shot.EXPERIMENT,
        lifelong.EXPERIMENT,
    )
    found = {e.name: e for e in experiments}
    if tuple(found) != NAMES:
        raise ImportError(f"the experiments {tuple(found)} are not the names {NAMES}")
    return found
