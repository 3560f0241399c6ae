"""`cgisnet train-segmentation`: stage 1 (KP-FCNN semantic segmentation) on a build folder.

Under `torchrun --nproc_per_node N -m cgisnet.cli train-segmentation …` it trains with DDP.
"""

from __future__ import annotations

import argparse
import json
import logging
from dataclasses import replace

from cgisnet.train.segmentation import PRESETS, segmentation_preset, train_segmentation

logger = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dataset", required=True, help="build folder (holds manifest.json)")
    parser.add_argument("--out", required=True, help="run folder (checkpoints, metrics, plots)")
    parser.add_argument("--preset", choices=sorted(PRESETS), default="small",
                        help="small: CPU minutes (the demo); paper: SPEC B.3 (default small)")  # fmt: skip
    parser.add_argument("--epochs", type=int, help="total epochs (default: the preset's)")
    parser.add_argument("--epoch-steps", type=int,
                        help="optimiser steps per epoch (0 = one pass over the train split)")  # fmt: skip
    parser.add_argument("--device", default="auto", help="auto, cpu or cuda[:i] (default auto)")
    parser.add_argument("--workers", type=int, help="DataLoader workers (default: the preset's)")
    parser.add_argument("--seed", type=int, default=0, help="data and weight-init seed")
    parser.add_argument("--no-resume", action="store_true",
                        help="start over even if RUN_DIR/last.pt exists")  # fmt: skip


def run(args: argparse.Namespace) -> int:
    overrides = {"device": args.device, "seed": args.seed}
    if args.workers is not None:
        overrides["num_workers"] = args.workers
    if args.epochs is not None:
        overrides["epochs"] = args.epochs
    if args.epoch_steps is not None:
        overrides["epoch_steps"] = args.epoch_steps or None
    cfg, net = segmentation_preset(args.preset, **overrides)
    summary = train_segmentation(
        args.dataset, args.out, cfg, replace(net, seed=args.seed), resume=not args.no_resume
    )
    logger.info("stage 1 done: %s", json.dumps(summary, sort_keys=True))
    return 0
