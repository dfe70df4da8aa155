"""The paper's experiments and the lifelong study, one command each (`sarl experiment NAME`;
docs/experiments.md). `registry.py` maps the names to the experiments, `runner.py` runs one.

Importing this package imports nothing: the command line lists the names without loading a simulator."""

#: Every experiment, in the order `sarl experiment all` runs them.
NAMES = (
    "q-user-policy",
    "q-state-size",
    "pg-learning-rates",
    "pg-vs-user",
    "transfer-headroom",
    "family",
    "zero-shot",
    "lifelong",
    "lifelong-family",
)
