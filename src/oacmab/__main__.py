"""``python -m oacmab``: the same as the ``oacmab`` command."""

import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
