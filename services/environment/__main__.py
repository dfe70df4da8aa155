"""`python -m services.environment` runs the environment service (services/environment/main.py)."""

from services.environment.main import main
from services.runtime import EXIT_UNMENDABLE, run_command

raise SystemExit(run_command(main, "sarl environment", EXIT_UNMENDABLE))
