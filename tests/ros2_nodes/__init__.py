"""Plain rclpy nodes, written as a ROS 2 user would write them, that the ROS 2 tests run as processes of
their own (tests/system/test_ros2.py)."""
