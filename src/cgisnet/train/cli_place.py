"""`cgisnet train-place`: stage 2, the CGiS-Net place head on the frozen stage-1 encoder.

    cgisnet train-place --dataset BUILD --out RUN --preset default --stage1 STAGE1/best.pt
    cgisnet train-place --dataset BUILD --out RUN --preset no_semantics      # no stage 1

Under `torchrun --nproc_per_node N -m cgisnet.cli train-place …` it trains with DDP.
"""

from __future__ import annotations

import argparse
import json
import logging
from dataclasses import replace

from cgisnet.train.presets_place import PLACE_PRESETS, place_preset

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dataset", required=True, help="build folder (holds manifest.json)")
    parser.add_argument("--out", required=True, help="run folder (checkpoints, metrics, plots)")
    parser.add_argument("--preset", choices=sorted(PLACE_PRESETS), default="default",
                        help="paper variant (default: default; demo: CPU minutes)")  # fmt: skip
    parser.add_argument("--stage1", help="stage-1 checkpoint (not used by no_semantics presets)")
    parser.add_argument("--epochs", type=int, help="total epochs (default: the preset's)")
    parser.add_argument("--device", default="auto", help="auto, cpu or cuda[:i] (default auto)")
    parser.add_argument("--workers", type=int, help="DataLoader workers (default: the preset's)")
    parser.add_argument("--other-negative", choices=("intended", "official"),
                        help="n* rule (default: the preset's, intended)")  # fmt: skip
    parser.add_argument("--cache-dir", help="where encoder caches live (default RUN/feature_cache)")
    parser.add_argument("--no-cache", action="store_true",
                        help="run the frozen encoder at every step (slow; for comparison)")  # fmt: skip
    parser.add_argument("--no-resume", action="store_true",
                        help="start over even if RUN/last.pt exists")  # fmt: skip
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    from cgisnet.train.place import train_place

    cfg = place_preset(args.preset)
    overrides: dict = {}
    if args.epochs is not None:
        overrides["epochs"] = args.epochs
    if args.workers is not None:
        overrides["num_workers"] = args.workers
    if args.other_negative is not None:
        overrides["other_negative"] = args.other_negative
    if args.cache_dir is not None:
        overrides["cache_dir"] = args.cache_dir
    if args.no_cache:
        overrides["use_cache"] = False
    cfg = replace(cfg, **overrides)
    summary = train_place(
        args.dataset,
        args.out,
        cfg,
        stage1_checkpoint=args.stage1,
        device=args.device,
        resume=not args.no_resume,
        progress=not args.quiet,
    )
    if summary.get("rank", 0) == 0:  # under torchrun only rank 0 tracks the best epoch
        log.info("stage 2 done: %s", json.dumps(summary, sort_keys=True))
    return 0
