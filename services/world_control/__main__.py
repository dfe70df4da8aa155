"""`python -m services.world_control` runs the world_control service (services/world_control/main.py)."""

from services.runtime import EXIT_UNMENDABLE, run_command
from services.world_control.main import main

raise SystemExit(run_command(main, "sarl world_control", EXIT_UNMENDABLE))
