"""`cgisnet study`: the data-scaling study (docs/results.md) — the pipeline at growing train sets.

    cgisnet study --out study                         # the default sizes; writes docs/results.md
    cgisnet study --out study --preset cpu            # the trimmed study docs/results.md reports
    cgisnet study --out study --set 'train_rooms=[12, 25]' --set results_md=null

One world (`out/world`), the same val and test rooms at every size, each size the whole pipeline
(`cgisnet.pipeline.study`); resumable step by step. Every field of `StudyConfig` can be changed
with `--set` (`--help-config` lists them).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from cgisnet.cli.options import add_config_arguments, config_from_args
from cgisnet.pipeline.study import PRESETS, StudyConfig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=Path("study"), help="output folder")
    add_config_arguments(parser, PRESETS, "default")


def run(args: argparse.Namespace) -> int:
    from cgisnet.pipeline.study import run_study

    run_study(config_from_args(args, StudyConfig, PRESETS), args.out)
    return 0
