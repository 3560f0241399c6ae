"""`cgisnet train-place`: stage 2, the CGiS-Net place head on the frozen stage-1 encoder.

    cgisnet train-place --dataset BUILD --out RUN --preset default --stage1 STAGE1/best.pt
    cgisnet train-place --dataset BUILD --out RUN --preset no_semantics      # no stage 1
    cgisnet train-place ... --set optimiser.lr=1e-3 --set tuples.other_negative=official

Every field of `PlaceConfig` can be changed with `--set` (`--help-config` lists them).
Under `torchrun --nproc_per_node N -m cgisnet train-place …` it trains with DDP.
"""

from __future__ import annotations

import argparse

from cgisnet.cli.options import add_run_arguments, check_device
from cgisnet.cli.training import add_method_config_arguments, method_config


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dataset", required=True, help="build folder (holds manifest.json)")
    parser.add_argument("--out", required=True, help="run folder (checkpoints, metrics, plots)")
    parser.add_argument("--stage1", help="stage-1 checkpoint (not used by no_semantics presets)")
    add_run_arguments(parser)
    add_method_config_arguments(parser, "cgisnet")


def run(args: argparse.Namespace) -> int:
    method, cfg = method_config(args, "cgisnet")
    check_device(args.device)
    method.train(
        args.dataset,
        args.out,
        cfg,
        args.device,
        not args.no_resume,
        not args.quiet,
        stage1=args.stage1,
    )
    return 0
