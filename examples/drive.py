"""Drive a sarl robot from outside sarl: zenoh and msgpack only, no sarl imports (README, "Drive the robot
from any language"). Switches the robot to a task, drives it for two seconds by Twist, prints what the
environment reports, and stops it.

    python examples/drive.py [tcp/HOST:7447] [ROBOT] [TASK]

Messages are msgpack maps keyed by field name; fields with defaults may be left out (a Twist of only
{"linear": {"x": 0.3}} is valid). An error reply's payload is a msgpack map too, {"code": ..., "text": ...}:
decide on the code (busy and unavailable: ask again; the others: this request will not succeed).
"""

import json
import sys
import threading
import time

import msgpack
import zenoh

endpoint = sys.argv[1] if len(sys.argv) > 1 else "tcp/127.0.0.1:7447"
robot = sys.argv[2] if len(sys.argv) > 2 else "tb0"
task = int(sys.argv[3]) if len(sys.argv) > 3 else 2

config = zenoh.Config()
config.insert_json5("mode", '"client"')
config.insert_json5("connect/endpoints", json.dumps([endpoint]))
config.insert_json5("scouting/multicast/enabled", "false")

latest, lock = {}, threading.Lock()


def on_state(sample):
    state = msgpack.unpackb(sample.payload.to_bytes())
    with lock:
        latest.update(state)


with zenoh.open(config) as session:
    sub = session.declare_subscriber(f"sarl/{robot}/env/state", on_state)

    # 1. switch the task: a query to world_control, answered by the TaskSpec it applied (or an error)
    request = msgpack.packb({"index": task, "robot": robot})
    for reply in session.get(f"sarl/{robot}/world/task", payload=request, timeout=10):
        if reply.ok is not None:
            spec = msgpack.unpackb(reply.ok.payload.to_bytes())
            print(f"task {spec['index']} applied: {spec['name']} (mu1 {spec['mu1']}, mu2 {spec['mu2']})")
        else:
            error = msgpack.unpackb(reply.err.payload.to_bytes())
            print(f"error ({error['code']}): {error['text']}")
            sys.exit(1)

    # 2. drive: Twists at 10 Hz (the environment stops the robot 0.5 s after the last one)
    for _ in range(20):
        session.put(f"sarl/{robot}/env/cmd_vel", msgpack.packb({"linear": {"x": 0.3}, "angular": {"z": 0.4}}))
        time.sleep(0.1)
    session.put(f"sarl/{robot}/env/cmd_vel", msgpack.packb({}))  # every field defaults to zero: stop

    # 3. read the state
    time.sleep(0.3)
    with lock:
        if not latest:
            print("no state received")
            sys.exit(1)
        obs = latest["observation"]
        print(
            f"episode {latest['episode']} step {latest['step']}: d {obs['d']:.2f} m, omega {obs['omega_deg']:.0f} deg, "
            f"pose ({obs['pose']['x']:.2f}, {obs['pose']['y']:.2f}), driven {latest['distance_driven']:.2f} m, "
            f"driven by {latest['controlled_by']}, task {latest['task_index']}"
        )
