"""world_control: the task catalog (paper tasks, sampled frictions, terrain, obstacles) and the friction
mapping. The zenoh service that applies tasks to the environment lives in `service.py`."""
