"""`cgisnet train-bow`: learn the SIFT + BoW vocabulary on a split's keyframe images.

    cgisnet train-bow --dataset BUILD --out bow.npz                      # train split, default
    cgisnet train-bow --dataset BUILD --out bow.npz --preset demo --set root_sift=true
    cgisnet evaluate --dataset BUILD --method bow.npz --out results/     # then use it

Every field of `SiftBowConfig` can be changed with `--set` (`--help-config` lists them). The
images are those the build kept (`images/<scan>/<frame:06d>.jpg`, the manifest's `image`).
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from cgisnet.cli.options import add_config_arguments, config_from_args
from cgisnet.io.errors import ConfigError
from cgisnet.methods.sift_bow.config import PRESETS, SiftBowConfig
from cgisnet.methods.sift_bow.train import summary_line, train_vocabulary


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dataset", type=Path, required=True, help="a `cgisnet build` folder")
    parser.add_argument("--out", type=Path, required=True, help="vocabulary file to write (.npz)")
    parser.add_argument(
        "--split",
        default="train",
        help="split whose images it learns from "
        "(default train: the test database is never looked at)",
    )
    parser.add_argument(
        "--max-images",
        type=int,
        metavar="N",
        help="images drawn from the split (same as --set max_images=N; 0 = all)",
    )
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_config_arguments(parser, PRESETS, "default")


def run(args: argparse.Namespace) -> int:
    cfg = config_from_args(args, SiftBowConfig, PRESETS)
    if args.max_images is not None:
        try:
            cfg = dataclasses.replace(cfg, max_images=args.max_images)
        except ValueError as exc:
            raise ConfigError(f"--max-images: {exc}") from None
    threads = int(getattr(args, "threads", 1))
    vocabulary, _ = train_vocabulary(
        args.dataset, args.out, cfg, args.split, not args.no_progress, threads, args.overwrite
    )
    print(summary_line(vocabulary, args.split, args.out))
    return 0
