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

from cgisnet.cli.options import add_run_arguments, check_device
from cgisnet.cli.training import add_method_config_arguments, method_config


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dataset", required=True, help="build folder (holds manifest.json)")
    parser.add_argument("--out", required=True, help="run folder (checkpoints, metrics, plots)")
    add_run_arguments(parser)
    add_method_config_arguments(parser, "netvlad")


def run(args: argparse.Namespace) -> int:
    from cgisnet.methods.netvlad.task import summary_line

    method, cfg = method_config(args, "netvlad")
    check_device(args.device)
    summary = method.train(
        args.dataset, args.out, cfg, args.device, not args.no_resume, not args.quiet
    )
    print(summary_line(summary))
    return 0
