"""`cgisnet train-point`: train a point-cloud baseline (PointNetVLAD, MinkLoc3D, Indoor DH3D).

    cgisnet train-point --method pointnetvlad --dataset BUILD --out RUN --preset demo
    cgisnet train-point --method pointnetvlad --dataset BUILD --out RUN --preset paper \\
        --set training.tuples.num_negatives=6 --set loop.epochs=5

`--preset` names one of the method's presets; every field of its config can be changed with
`--set` (`--method M --help-config` lists them). The trained `RUN/best.pt` is evaluated by
`cgisnet evaluate --method RUN/best.pt`. The methods are the registry's point baselines
(`cgisnet.methods.registry.POINT_METHODS`).
"""

from __future__ import annotations

import argparse

from cgisnet.cli.options import add_run_arguments, check_device
from cgisnet.cli.training import add_choice_config_arguments, method_config
from cgisnet.methods.registry import POINT_METHODS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dataset", required=True, help="build folder (holds manifest.json)")
    parser.add_argument("--out", required=True, help="run folder (checkpoints, metrics, plots)")
    add_run_arguments(parser)
    add_choice_config_arguments(parser, POINT_METHODS)


def run(args: argparse.Namespace) -> int:
    method, cfg = method_config(args)
    check_device(args.device)
    # The loop logs the one-line summary ("… done: best val_recall_at_1 … -> RUN").
    method.train(args.dataset, args.out, cfg, args.device, not args.no_resume, not args.quiet)
    return 0
