"""`python -m plc`: the cablecell command line."""

import sys

from plc.app.cli import main

if __name__ == "__main__":  # not when a spawned process (the plot process, the virtual cell) imports it
    sys.exit(main())
