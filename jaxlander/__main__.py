"""`python -m jaxlander ...`: the `jaxlander` command (jaxlander.cli.main)."""

import sys

from jaxlander.cli import main

if __name__ == "__main__":
    sys.exit(main())
