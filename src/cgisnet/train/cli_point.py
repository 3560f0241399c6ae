"""`cgisnet train-point`: train a point-cloud baseline (PointNetVLAD, …) on a build.

    cgisnet train-point --method pointnetvlad --dataset BUILD --out RUN --preset demo
    cgisnet train-point --method pointnetvlad --dataset BUILD --out RUN --preset paper \\
        --set training.tuples.num_negatives=6 --set loop.epochs=5

`--preset` names one of the method's presets (`METHODS[m].presets`); every field of its config
can be changed with `--set` (`--method M --help-config` lists them). The trained `RUN/best.pt`
is evaluated by `cgisnet evaluate --method RUN/best.pt`. A method is added by one entry of
`METHODS`: its `train.point_baseline.PointMethod` (config class, presets, network factory, …).
"""

from __future__ import annotations

import argparse

from cgisnet.io.config import add_config_arguments, config_from_args
from cgisnet.io.errors import ConfigError
from cgisnet.retrieval.cli_evaluate import check_device
from cgisnet.train.cli_segmentation import add_run_arguments
from cgisnet.train.point_baseline import PointMethod
from cgisnet.train.presets_dh3d import INDOOR_DH3D_METHOD
from cgisnet.train.presets_minkloc3d import MINKLOC3D_METHOD
from cgisnet.train.presets_point import POINTNETVLAD_METHOD

METHODS: dict[str, PointMethod] = {
    "pointnetvlad": POINTNETVLAD_METHOD,
    "dh3d": INDOOR_DH3D_METHOD,
    "minkloc3d": MINKLOC3D_METHOD,
}
"""method name → how `train-point` builds, feeds and saves it."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--method", required=True, choices=sorted(METHODS), help="which point baseline to train"
    )
    parser.add_argument("--dataset", required=True, help="build folder (holds manifest.json)")
    parser.add_argument("--out", required=True, help="run folder (checkpoints, metrics, plots)")
    parser.add_argument(
        "--preset",
        help="the method's starting configuration (default: its default preset; "
        + "; ".join(f"{k}: {', '.join(sorted(m.presets))}" for k, m in sorted(METHODS.items()))
        + ")",
    )
    add_run_arguments(parser)
    add_config_arguments(parser, None, None)  # --preset is per method, above


def resolve(args: argparse.Namespace):
    """(method, resolved config) of the arguments (prints and exits for --show/--help-config)."""
    method = METHODS[args.method]
    if args.preset is None:
        args.preset = method.default_preset
    if args.preset not in method.presets:
        raise ConfigError(
            f"--preset {args.preset!r}: {args.method} has the presets "
            f"{', '.join(sorted(method.presets))}"
        )
    return method, config_from_args(args, method.config_cls, method.presets)


def run(args: argparse.Namespace) -> int:
    from cgisnet.train.point_baseline import train_point_baseline

    method, cfg = resolve(args)
    check_device(args.device)
    # The loop logs the one-line summary ("… done: best val_recall_at_1 … -> RUN").
    train_point_baseline(
        method, args.dataset, args.out, cfg, args.device, not args.no_resume, not args.quiet
    )
    return 0
