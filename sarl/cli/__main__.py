"""`python -m sarl.cli` is the `sarl` command."""

import sys

from sarl.cli import main

sys.exit(main())
