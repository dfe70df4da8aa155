"""Call a std_srvs/Trigger service once it is there, as `ros2 service call SERVICE std_srvs/srv/Trigger`
would, and print its reply.

    python call_trigger.py /tb0/sarl/placed
"""

import sys

import rclpy
from rclpy.node import Node
from std_srvs.srv import Trigger


def main() -> None:
    rclpy.init()
    node = Node("operator")
    client = node.create_client(Trigger, sys.argv[1])
    if not client.wait_for_service(timeout_sec=30.0):
        print(f"no service {sys.argv[1]}", flush=True)
        raise SystemExit(1)
    future = client.call_async(Trigger.Request())
    rclpy.spin_until_future_complete(node, future, timeout_sec=30.0)
    reply = future.result()
    print(f"success={reply.success} message={reply.message}", flush=True)
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()
