"""`python -m jaxlander.cli ...`, as the `jaxlander` command."""

import sys

from jaxlander.cli import main

sys.exit(main())
