"""`python -m plc`: the cablecell command line."""

import sys

from plc.app.cli import main

sys.exit(main())
