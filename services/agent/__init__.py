"""The agent service: runs the curriculum (which task, how many episodes, which policy acts), one `rollout`
per episode through the environment (`remote_env.RemoteEnv` over zenoh), and delivers every trajectory to
the learner exactly once (`delivery.py`, `outbox.py`). `service.py` is the shell; the rest is its core."""
