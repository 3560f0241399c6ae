"""`cgisnet upgrade-database`: store the registration keypoints of a place database saved
before re-ranking (its entries' clouds are read once; `cgisnet query --rerank K` then reads the
stored keypoints instead).

    cgisnet upgrade-database --database map/ --method RUN/best.pt
"""

from __future__ import annotations

import argparse
from pathlib import Path

from cgisnet.cli.options import (
    add_config_arguments,
    add_method_arguments,
    check_device,
    config_from_args,
)
from cgisnet.retrieval.evaluate import PRESETS, EvaluateConfig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--database", type=Path, required=True, help="place database folder")
    add_method_arguments(parser)
    add_config_arguments(parser, PRESETS, "default")


def run(args: argparse.Namespace) -> int:
    from cgisnet.query.database_clouds import upgrade_database
    from cgisnet.query.recognizer import PlaceRecognizer

    cfg = config_from_args(args, EvaluateConfig, PRESETS)
    check_device(args.device)
    recognizer = PlaceRecognizer.from_paths(args.method, args.database, args.device)
    path = upgrade_database(
        args.database, recognizer.database, cfg.rerank.registration, recognizer.describer
    )
    print(f"{args.database}: registration keypoints of {len(recognizer.database)} places -> {path}")
    return 0
