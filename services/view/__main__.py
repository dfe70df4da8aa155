"""`python -m services.view` runs the live view (services/view/main.py)."""

from services.view.main import main

raise SystemExit(main())
