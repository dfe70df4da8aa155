"""environment: the pybullet TurtleBot 2 rescue task.

Importing this package registers the Gymnasium environments ``TurtleBotRescue-v0`` (continuous),
``TurtleBotRescueDiscrete-v0`` (F/L/R) and ``TurtleBotRescueFamily-v0`` (a task of the rescue family per
episode). The core (`core.RescueEnvCore`) has no network dependency; the
zenoh service lives in `service.py`.
"""

import gymnasium as _gym

CONTINUOUS_ID = "TurtleBotRescue-v0"
DISCRETE_ID = "TurtleBotRescueDiscrete-v0"
FAMILY_ID = "TurtleBotRescueFamily-v0"

_ENTRIES = (
    (CONTINUOUS_ID, "TurtleBotRescueEnv"),
    (DISCRETE_ID, "TurtleBotRescueDiscreteEnv"),
    (FAMILY_ID, "TurtleBotRescueFamilyEnv"),
)
for _id, _entry in _ENTRIES:
    if _id not in _gym.registry:
        _gym.register(id=_id, entry_point=f"services.environment.gym_env:{_entry}")
