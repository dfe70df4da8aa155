"""`python -m services.teleop` runs the keyboard client (services/teleop/main.py)."""

from services.runtime import EXIT_UNMENDABLE, run_command
from services.teleop.main import main

raise SystemExit(run_command(main, "sarl teleop", EXIT_UNMENDABLE))
