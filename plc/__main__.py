"""`python -m plc`: the cablecell command line."""

import sys

from plc.app.cli import main

if __name__ == "__main__":  # not when a spawned process (the virtual cell's plant process) imports it
    sys.exit(main())
