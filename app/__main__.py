"""``python -m atm4d`` is the ``atm4d`` command."""

import sys

from atm4d.cli import main

if __name__ == "__main__":
    sys.exit(main())
