"""environment: the pybullet TurtleBot 2 rescue task.

Importing this package registers the Gymnasium environments ``TurtleBotRescue-v0`` (continuous) and
``TurtleBotRescueDiscrete-v0`` (F/L/R). The core (`core.RescueEnvCore`) has no network dependency; the
zenoh service lives in `service.py`.
"""

import gymnasium as _gym

CONTINUOUS_ID = "TurtleBotRescue-v0"
DISCRETE_ID = "TurtleBotRescueDiscrete-v0"

for _id, _entry in ((CONTINUOUS_ID, "TurtleBotRescueEnv"), (DISCRETE_ID, "TurtleBotRescueDiscreteEnv")):
    if _id not in _gym.registry:
        _gym.register(id=_id, entry_point=f"services.environment.gym_env:{_entry}")
