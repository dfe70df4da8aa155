"""`python -m services.learner` runs the learner service (services/learner/main.py)."""

from services.learner.main import main
from services.runtime import EXIT_UNMENDABLE, run_command

raise SystemExit(run_command(main, "sarl learner", EXIT_UNMENDABLE))
