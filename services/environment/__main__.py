"""`python -m services.environment` runs the environment service."""

from services.environment.service import main

raise SystemExit(main())
