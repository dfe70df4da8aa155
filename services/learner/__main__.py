"""`python -m services.learner` runs the learner service (services/learner/main.py)."""

from services.learner.main import main
from services.runtime import run_command

raise SystemExit(run_command(main, "sarl learner"))
