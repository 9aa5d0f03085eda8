"""`python -m oscid`: the same as the `oscid` command."""

import sys

from oscid.cli import main

sys.exit(main())
