"""`cgisnet report RESULTS.json [...] --out DIR`: tables, plots, figures and query pages.

    cgisnet report results/*.json --out report
    cgisnet report results/*.json --out report --set figure_pairs=5 --set thumbnail_limit=50

What it writes is `cgisnet.report.write`'s; every field of `ReportConfig` can be changed with
`--set` (`--help-config` lists them).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from cgisnet.cli.options import add_config_arguments, config_from_args
from cgisnet.report.write import PRESETS, ReportConfig, write_report


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("results", nargs="+", type=Path, help="results.json files of evaluations")
    parser.add_argument("--out", type=Path, required=True, help="folder to write the report into")
    add_config_arguments(parser, PRESETS, "default")


def run(args: argparse.Namespace) -> int:
    write_report(args.results, args.out, config_from_args(args, ReportConfig, PRESETS))
    return 0
