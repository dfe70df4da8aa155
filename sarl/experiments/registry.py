"""Every experiment of `sarl experiment NAME` by name (docs/experiments.md)."""

from __future__ import annotations

from sarl.experiments import (
    NAMES,
    family_headroom,
    lifelong,
    lifelong_family,
    lifelong_family_report,
    pg_tables,
    q_figures,
    transfer_headroom,
    zero_shot,
)
from sarl.experiments.over_services import run_lifelong_chain
from sarl.experiments.runner import Experiment

#: The study on the rescue family: its jobs and analysis (lifelong_family.py), its report and plots
#: (lifelong_family_report.py, which reads the analysis), its chains those of chains.py.
LIFELONG_FAMILY = Experiment(
    name="lifelong-family",
    summary="LPG-FTW and PG-ELLA against every simple start (scratch, θ = 0, naive transfer, the single best θ, "
    "a descriptor regression) and the oracle on 30 tasks of the rescue family",
    default_seeds=5,
    jobs=lifelong_family.jobs,
    run_job=run_lifelong_chain,
    analyze=lifelong_family.analyze,
    report=lifelong_family_report.report,
    plots=lifelong_family_report.plots,
)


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
        LIFELONG_FAMILY,
    )
    found = {e.name: e for e in experiments}
    if tuple(found) != NAMES:
        raise ImportError(f"the experiments {tuple(found)} are not the names {NAMES}")
    return found
