"""The options of the two pipeline commands (`cgisnet demo`, `cgisnet bench`) and their run."""

from __future__ import annotations

import argparse
from pathlib import Path

from cgisnet.cli.options import add_config_arguments, config_from_args
from cgisnet.pipeline.config import PRESETS, PipelineConfig


def add_pipeline_arguments(parser: argparse.ArgumentParser, preset: str) -> None:
    """--out, --scans and the config options of a pipeline run starting from `preset`."""
    parser.add_argument(
        "--out", type=Path, default=Path(preset), help=f"output folder (default {preset})"
    )
    parser.add_argument(
        "--scans", type=Path, help="a ScanNet-layout folder to use instead of the generated world"
    )
    add_config_arguments(parser, PRESETS, preset)


def run_pipeline_command(args: argparse.Namespace) -> int:
    from cgisnet.pipeline.run import run_pipeline

    run_pipeline(config_from_args(args, PipelineConfig, PRESETS), args.out, args.scans)
    return 0
