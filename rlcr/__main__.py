"""`python -m rlcr`: the `rlcr` command."""

import sys

from rlcr.cli import main

sys.exit(main())
