"""sarl in ROS 2 (docs/ros2.md): the bridge that mirrors each robot into ROS 2 topics and takes their
cmd_vel back (`sarl ros2`, `sarl up --ros2`). Needs the `ros2` extra (rclpy and the message packages)."""
