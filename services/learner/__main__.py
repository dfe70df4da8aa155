"""`python -m services.learner` runs the learner service."""

from services.learner.service import main

raise SystemExit(main())
