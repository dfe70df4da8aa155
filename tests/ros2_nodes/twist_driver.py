"""Publish a Twist on a robot's cmd_vel at 20 Hz, as a ROS 2 teleop node does, once the topic has a
subscriber: first one with a NaN in it (with --nan), then COUNT commands (LINEAR m/s, ANGULAR rad/s), with
the default QoS or with `qos_profile_sensor_data`; print "sent" and exit.

    python twist_driver.py /tb0/cmd_vel 0.3 0.0 40 default|sensor_data [--nan]
"""

import sys
import time

import rclpy
from geometry_msgs.msg import Twist
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data


def main() -> None:
    topic, linear, angular, count, qos = (
        sys.argv[1],
        float(sys.argv[2]),
        float(sys.argv[3]),
        int(sys.argv[4]),
        sys.argv[5],
    )
    rclpy.init()
    node = Node("twist_driver")
    pub = node.create_publisher(Twist, topic, qos_profile_sensor_data if qos == "sensor_data" else 10)
    deadline = time.monotonic() + 30.0
    while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    commands = []
    if "--nan" in sys.argv:
        bad = Twist()
        bad.linear.x = float("nan")
        commands.append(bad)
    for _ in range(count):
        msg = Twist()
        msg.linear.x, msg.angular.z = linear, angular
        commands.append(msg)
    for msg in commands:
        pub.publish(msg)
        time.sleep(0.05)
    print("sent", flush=True)
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()
