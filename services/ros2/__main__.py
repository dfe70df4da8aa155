"""`python -m services.ros2` runs one robot's ROS 2 bridge (services/ros2/main.py)."""

from services.ros2.main import main
from services.runtime import EXIT_UNMENDABLE, run_command

raise SystemExit(run_command(main, "sarl ros2", EXIT_UNMENDABLE))
