"""A node that gets a robot's odometry wrong until stdin ends, with a Twist subscriber on /R/cmd_vel:
`type`: geometry_msgs/PoseStamped on /R/odom; `nan`: nav_msgs/Odometry, every other one with a NaN.

    python wrong_odom.py /tb0 type|nan
"""

import sys
import threading

import rclpy
from geometry_msgs.msg import PoseStamped, Twist
from nav_msgs.msg import Odometry
from rclpy.node import Node


def main() -> None:
    ns, how = sys.argv[1], sys.argv[2]
    rclpy.init()
    node = Node("wrong_robot")
    pub = node.create_publisher(PoseStamped if how == "type" else Odometry, f"{ns}/odom", 10)
    node.create_subscription(Twist, f"{ns}/cmd_vel", lambda m: None, 10)
    done = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()
    print("up", flush=True)
    n = 0
    while not done.is_set():
        msg = PoseStamped() if how == "type" else Odometry()
        if how == "nan":
            msg.pose.pose.orientation.w = 1.0
            msg.pose.pose.position.x = float("nan") if n % 2 else 0.5
        pub.publish(msg)
        n += 1
        rclpy.spin_once(node, timeout_sec=0.1)
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()
