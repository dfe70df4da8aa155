"""`python -m services.world_control` runs the world_control service."""

from services.world_control.service import main

raise SystemExit(main())
