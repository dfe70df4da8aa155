"""`python -m services.teleop` runs the teleop service."""

from services.teleop.service import main

raise SystemExit(main())
