"""`cgisnet extract`: descriptors of a split's keyframes → FILE.npz (and optionally a place database).

    cgisnet extract --dataset BUILD --split test --method histogram --out test.npz \\
        --database map/            # the split's evaluation-database keyframes, searchable later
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
from cgisnet.io.errors import ConfigError
from cgisnet.retrieval.evaluate import PRESETS, EvaluateConfig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dataset", type=Path, required=True, help="a `cgisnet build` folder")
    parser.add_argument("--split", default="test", help="split to describe (default test)")
    add_method_arguments(parser)
    parser.add_argument("--out", type=Path, required=True, help="descriptors file (.npz)")
    parser.add_argument(
        "--database",
        type=Path,
        help="also save a place database (folder) of the split's evaluation-database keyframes",
    )
    parser.add_argument(
        "--all-in-database",
        action="store_true",
        help="put every keyframe of the split in --database, not only the evaluation database",
    )
    add_config_arguments(parser, PRESETS, "default")


def run(args: argparse.Namespace) -> int:
    from cgisnet.methods.registry import load_describer
    from cgisnet.retrieval.extract import extract_split, extraction_line

    cfg = config_from_args(args, EvaluateConfig, PRESETS)
    check_device(args.device)
    if args.all_in_database and args.database is None:
        raise ConfigError("--all-in-database needs --database DIR")
    describer = load_describer(args.method, args.device)
    done = extract_split(
        args.dataset,
        args.split,
        describer,
        args.out,
        database=args.database,
        all_in_database=args.all_in_database,
        factory=cfg.protocol.factory,
        metric=cfg.protocol.metric,
        batch_size=cfg.batch_size,
        method_spec=str(args.method),
        progress=not args.no_progress,
    )
    print(extraction_line(done, describer, args.split, args.out, args.database))
    if args.database is not None:  # the registration keypoints re-ranking reads, stored once
        from cgisnet.query.database_clouds import upgrade_database
        from cgisnet.query.recognizer import open_database

        path = upgrade_database(
            args.database, open_database(args.database), cfg.rerank.registration, describer
        )
        print(f"registration keypoints of {done.database_size} places -> {path}")
    return 0
