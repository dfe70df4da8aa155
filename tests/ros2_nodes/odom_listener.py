"""Subscribe to a robot's odometry twice, with the default QoS (depth 10) and with
`qos_profile_sensor_data`; print "ready" once both see the publisher. Then read a count N from stdin,
spin until the default subscription has heard N messages (10 s at most), and write every pose heard to a
JSON file: {"default": [[sec, nanosec, x, y, qz, qw], ...], "sensor_data": [...]}.

    python odom_listener.py /tb0/odom OUT.json
"""

import json
import sys
import threading
import time

import rclpy
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data


def main() -> None:
    topic, out = sys.argv[1], sys.argv[2]
    rclpy.init()
    node = Node("odom_listener")
    heard = {"default": [], "sensor_data": []}

    def keep(name):
        def on(msg):
            p, q = msg.pose.pose.position, msg.pose.pose.orientation
            heard[name].append([msg.header.stamp.sec, msg.header.stamp.nanosec, p.x, p.y, q.z, q.w])

        return on

    subs = [
        node.create_subscription(Odometry, topic, keep("default"), 10),
        node.create_subscription(Odometry, topic, keep("sensor_data"), qos_profile_sensor_data),
    ]
    expected = []
    threading.Thread(target=lambda: expected.append(int(sys.stdin.readline())), daemon=True).start()
    ready = False
    while not expected:
        rclpy.spin_once(node, timeout_sec=0.05)
        if not ready and all(s.get_publisher_count() > 0 for s in subs):
            ready = True
            print("ready", flush=True)
    deadline = time.monotonic() + 10.0
    while len(heard["default"]) < expected[0] and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    with open(out, "w") as f:
        json.dump(heard, f)
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()
