"""The paper's experiments and the lifelong study, one command each (`sarl experiment NAME`;
docs/experiments.md)."""

from __future__ import annotations

#: Every experiment, in the order `sarl experiment all` runs them (the registry imports them lazily).
NAMES = ("q-user-policy", "q-state-size", "pg-learning-rates", "pg-vs-user", "transfer-headroom", "lifelong")


def registry() -> dict:
    """name -> `runner.Experiment`, in the order `sarl experiment all` runs them."""
    from sarl.experiments import headroom, lifelong, pg_tables, q_figures

    experiments = (
        q_figures.USER_POLICY,
        q_figures.STATE_SIZE,
        pg_tables.LEARNING_RATES,
        pg_tables.VS_USER,
        headroom.HEADROOM,
        lifelong.EXPERIMENT,
    )
    found = {e.name: e for e in experiments}
    assert tuple(found) == NAMES
    return found
