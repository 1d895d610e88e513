"""``python -m jaxlift``: the ``jaxlift`` command."""

import sys

from jaxlift.cli import main

if __name__ == "__main__":
    sys.exit(main())
