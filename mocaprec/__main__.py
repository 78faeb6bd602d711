"""``python -m mocaprec``: the command line."""

import sys

from mocaprec.cli import main

sys.exit(main())
