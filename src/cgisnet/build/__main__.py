"""`python -m cgisnet.build ...` = `cgisnet build ...` (handy where only this step is wanted)."""

from __future__ import annotations

import argparse
import logging
import sys

from cgisnet.build import cli
from cgisnet.build.cli import add_arguments, run


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cgisnet build", description=cli.__doc__)
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    add_arguments(parser)
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(levelname)s %(name)s: %(message)s",
    )
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
