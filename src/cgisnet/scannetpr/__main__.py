"""`python -m cgisnet.scannetpr ...` = `cgisnet build ...` (handy where only this step is wanted)."""

from __future__ import annotations

import argparse
import logging
import sys

from cgisnet.io.config import print_error
from cgisnet.io.errors import CgisnetError
from cgisnet.scannetpr import cli
from cgisnet.scannetpr.cli import add_arguments, run


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cgisnet build", description=cli.__doc__)
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    add_arguments(parser)
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(levelname)s %(name)s: %(message)s",
    )
    try:
        return run(args)
    except CgisnetError as exc:
        print_error("build", exc)
        return 1


if __name__ == "__main__":
    sys.exit(main())
