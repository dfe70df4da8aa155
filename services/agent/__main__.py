"""`python -m services.agent` runs the agent service."""

from services.agent.service import main

raise SystemExit(main())
