"""`python -m jaxlander.cli ...`, as the `jaxlander` command."""

import sys

from jaxlander.cli import main

if __name__ == "__main__":
    sys.exit(main())
