"""`cgisnet train-netvlad`: the NetVLAD image baseline (VGG16 trunk, NetVLAD K = 64) on a build's
keyframe images.

    cgisnet train-netvlad --dataset BUILD --out RUN --preset paper_reduction_quadruplet
    cgisnet train-netvlad --dataset BUILD --out RUN --preset paper_triplet
    cgisnet train-netvlad ... --set model.trunk_weights=none --set loop.epochs=10
    cgisnet evaluate --dataset BUILD --method RUN/best.pt ...

Every field of `NetVLADTrainConfig` can be changed with `--set` (`--help-config` lists them).
The build must keep its keyframe images (`keyframe_images`, the default).
"""

from __future__ import annotations

import argparse

from cgisnet.io.config import add_config_arguments, config_from_args
from cgisnet.retrieval.cli_evaluate import check_device
from cgisnet.train.cli_segmentation import add_run_arguments
from cgisnet.train.presets_netvlad import PRESETS, NetVLADTrainConfig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dataset", required=True, help="build folder (holds manifest.json)")
    parser.add_argument("--out", required=True, help="run folder (checkpoints, metrics, plots)")
    add_run_arguments(parser)
    add_config_arguments(parser, PRESETS, "paper_reduction_quadruplet")


def run(args: argparse.Namespace) -> int:
    from cgisnet.train.image_netvlad import train_image_netvlad

    cfg = config_from_args(args, NetVLADTrainConfig, PRESETS)
    check_device(args.device)
    summary = train_image_netvlad(
        args.dataset, args.out, cfg, args.device, not args.no_resume, not args.quiet
    )
    print(summary_line(summary))
    return 0


def summary_line(summary: dict) -> str:
    """One line: method, best val Recall@1 and its epoch, the untrained value, the checkpoint."""

    def pct(value) -> str:
        return "-" if value is None else f"{100 * value:.2f} %"

    return (
        f"train-netvlad: {summary['method']}: best val R@1 "
        f"{pct(summary.get('best_val_recall_at_1'))} at epoch {summary['best_epoch']} "
        f"(untrained {pct(summary.get('untrained_val_recall_at_1'))}, {summary['epochs']} "
        f"epochs) -> {summary['checkpoint_best'] or summary['checkpoint_last']}"
    )
