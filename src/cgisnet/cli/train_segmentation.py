"""`cgisnet train-segmentation`: stage 1 (KP-FCNN semantic segmentation) on a build folder.

    cgisnet train-segmentation --dataset BUILD --out RUN --preset small
    cgisnet train-segmentation --dataset BUILD --out RUN --preset paper --set loop.epochs=100

Every field of `SegmentationConfig` can be changed with `--set` (`--help-config` lists them).
Under `torchrun --nproc_per_node N -m cgisnet train-segmentation …` it trains with DDP.
"""

from __future__ import annotations

import argparse

from cgisnet.cli.options import (
    add_config_arguments,
    add_run_arguments,
    check_device,
    config_from_args,
)
from cgisnet.methods.cgisnet.stage1_presets import PRESETS, SegmentationConfig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dataset", required=True, help="build folder (holds manifest.json)")
    parser.add_argument("--out", required=True, help="run folder (checkpoints, metrics, plots)")
    add_run_arguments(parser)
    add_config_arguments(parser, PRESETS, "small")


def run(args: argparse.Namespace) -> int:
    from cgisnet.methods.cgisnet.stage1 import train_segmentation

    cfg = config_from_args(args, SegmentationConfig, PRESETS)
    check_device(args.device)
    train_segmentation(args.dataset, args.out, cfg, args.device, not args.no_resume, not args.quiet)
    return 0
