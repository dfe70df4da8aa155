"""The learner service: fits the active algorithm (`algorithms.py`: Q-learning, REINFORCE, eNAC, PGPE,
PG-ELLA, LPG-FTW) to the trajectories it takes exactly once (`core.py`, `exactly_once.py`), journals them,
checkpoints, swaps algorithms at run time and publishes policies. `service.py` is the shell."""
