"""`python -m services.agent` runs the agent service (services/agent/main.py)."""

from services.agent.main import main
from services.runtime import EXIT_UNMENDABLE, run_command

raise SystemExit(run_command(main, "sarl agent", EXIT_UNMENDABLE))
