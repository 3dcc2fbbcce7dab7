"""``python -m oacmab.service mission ...`` / ``serve ...`` (the same as ``oacmab ...``)."""

from __future__ import annotations

import argparse
import sys

from ..errors import UserError
from .commands import register


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="oacmab")
    register(parser.add_subparsers(dest="command", required=True, metavar="COMMAND"))
    args = parser.parse_args(argv)
    try:
        return int(args.handler(args))
    except UserError as exc:
        print(f"oacmab: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
