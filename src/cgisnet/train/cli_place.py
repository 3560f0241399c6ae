"""`cgisnet train-place`: stage 2, the CGiS-Net place head on the frozen stage-1 encoder.

    cgisnet train-place --dataset BUILD --out RUN --preset default --stage1 STAGE1/best.pt
    cgisnet train-place --dataset BUILD --out RUN --preset no_semantics      # no stage 1
    cgisnet train-place ... --set optimiser.lr=1e-3 --set tuples.other_negative=official

Every field of `PlaceConfig` can be changed with `--set` (`--help-config` lists them).
Under `torchrun --nproc_per_node N -m cgisnet.cli train-place …` it trains with DDP.
"""

from __future__ import annotations

import argparse

from cgisnet.io.config import add_config_arguments, config_from_args
from cgisnet.retrieval.cli_evaluate import check_device
from cgisnet.train.cli_segmentation import add_run_arguments
from cgisnet.train.presets_place import PRESETS, PlaceConfig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dataset", required=True, help="build folder (holds manifest.json)")
    parser.add_argument("--out", required=True, help="run folder (checkpoints, metrics, plots)")
    parser.add_argument("--stage1", help="stage-1 checkpoint (not used by no_semantics presets)")
    add_run_arguments(parser)
    add_config_arguments(parser, PRESETS, "default")


def run(args: argparse.Namespace) -> int:
    from cgisnet.train.place import train_place

    cfg = config_from_args(args, PlaceConfig, PRESETS)
    check_device(args.device)
    train_place(
        args.dataset, args.out, cfg, args.stage1, args.device, not args.no_resume, not args.quiet
    )
    return 0
