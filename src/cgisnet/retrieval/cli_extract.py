"""`cgisnet extract`: descriptors of a split's keyframes → FILE.npz (and optionally a place database).

    cgisnet extract --dataset BUILD --split test --method histogram --out test.npz \\
        --database map/            # the split's evaluation-database keyframes, searchable later
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from cgisnet.errors import FormatError

log = logging.getLogger(__name__)


def add_method_arguments(parser: argparse.ArgumentParser, required: bool = True) -> None:
    """--method, --device, --batch-size, --no-progress (shared by extract, evaluate and query)."""
    parser.add_argument(
        "--method",
        required=required,
        help="'random', 'histogram' or the path of a stage-2 checkpoint",
    )
    parser.add_argument("--device", default="auto", help="cpu, cuda, cuda:N or auto (checkpoints)")
    parser.add_argument("--batch-size", type=int, default=16, help="clouds per describe() call")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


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
    parser.add_argument("--factory", default="Flat", help="faiss index factory (default Flat)")


def run(args: argparse.Namespace) -> int:
    from cgisnet.baselines.describer import load_describer
    from cgisnet.retrieval.extract import (
        DatasetError,
        database_records,
        describe_batches,
        eval_ground_truth,
        open_split,
        save_descriptors,
    )

    if args.all_in_database and args.database is None:
        print("cgisnet extract: error: --all-in-database needs --database DIR", file=sys.stderr)
        return 2
    try:
        build = open_split(args.dataset, args.split)
        describer = load_describer(args.method, args.device)
        x, seconds = describe_batches(describer, build, args.batch_size, not args.no_progress)
        per_cloud = seconds / len(x)
        save_descriptors(
            args.out,
            build.keys,
            x,
            method=describer.name,
            config={"describer": describer.config(), "method_spec": str(args.method)},
            split=args.split,
            seconds_per_cloud=per_cloud,
        )
        line = (
            f"{describer.name}: {len(x)} {args.split} keyframes, {describer.dim}-d, "
            f"{1000 * per_cloud:.2f} ms per cloud -> {args.out}"
        )
        if args.database is not None:
            from cgisnet.retrieval.database import PlaceDatabase

            if args.all_in_database:
                rows = list(range(len(build.keyframes)))
            else:
                wanted = set(eval_ground_truth(build)["database"])
                rows = [i for i, kf in enumerate(build.keyframes) if kf["id"] in wanted]
            keyframes = [build.keyframes[i] for i in rows]
            db = PlaceDatabase.build(
                x[rows], database_records(build, keyframes, describer.name), args.factory
            )
            db.save(args.database)
            line += f"; database of {len(db)} places -> {args.database}"
    except (DatasetError, FormatError, FileNotFoundError, RuntimeError, ValueError) as exc:
        print(f"cgisnet extract: error: {exc}", file=sys.stderr)
        return 1
    print(line)
    return 0
