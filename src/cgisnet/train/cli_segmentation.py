"""`cgisnet train-segmentation`: stage 1 (KP-FCNN semantic segmentation) on a build folder.

    cgisnet train-segmentation --dataset BUILD --out RUN --preset small
    cgisnet train-segmentation --dataset BUILD --out RUN --preset paper --set loop.epochs=100

Every field of `SegmentationConfig` can be changed with `--set` (`--help-config` lists them).
Under `torchrun --nproc_per_node N -m cgisnet.cli train-segmentation …` it trains with DDP.
"""

from __future__ import annotations

import argparse

from cgisnet.io.config import add_config_arguments, config_from_args
from cgisnet.io.errors import ConfigError
from cgisnet.retrieval.cli_evaluate import check_device
from cgisnet.train.presets_segmentation import PRESETS, SegmentationConfig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dataset", required=True, help="build folder (holds manifest.json)")
    parser.add_argument("--out", required=True, help="run folder (checkpoints, metrics, plots)")
    add_run_arguments(parser)
    add_config_arguments(parser, PRESETS, "small")


def add_run_arguments(parser: argparse.ArgumentParser) -> None:
    """--device, --no-resume, --quiet (both training commands)."""
    parser.add_argument("--device", default="auto", help="auto, cpu or cuda[:i] (default auto)")
    parser.add_argument(
        "--no-resume", action="store_true", help="start over even if RUN/last.pt exists"
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    from cgisnet.train.segmentation import train_segmentation

    cfg = config_from_args(args, SegmentationConfig, PRESETS)
    check_device(args.device)
    if cfg.loop.epochs < 1:  # stage 1 validates no untrained network: 0 epochs write nothing
        raise ConfigError(f"loop.epochs must be >= 1 for stage 1, got {cfg.loop.epochs}")
    train_segmentation(args.dataset, args.out, cfg, args.device, not args.no_resume, not args.quiet)
    return 0
