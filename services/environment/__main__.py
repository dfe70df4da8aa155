"""`python -m services.environment` runs the environment service (services/environment/main.py)."""

from services.environment.main import main
from services.runtime import run_command

raise SystemExit(run_command(main, "sarl environment"))
