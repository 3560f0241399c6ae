"""`cgisnet query`: the top-k places of clouds (or of frames of a scan) from a saved database.

    cgisnet query --database map/ --method histogram --cloud a.ply b.ply -k 5
    cgisnet query --database map/ --method histogram --scan scans/scene0707_00 --frames 0:300:30
    cgisnet query --database map/ --method vocab.npz --image frame.jpg -k 5   (an image method)

A scan's frames are cropped out of its reconstruction exactly as the builder crops keyframes
(`build.crop.crop_frame`, BuildConfig defaults, `--crop` recipe, or a build's `--build-config`),
zero-meaned, then described. Frames that cannot be used (invalid pose, unreadable depth, empty
crop) are skipped with a warning and counted.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from cgisnet.cli.options import (
    add_config_arguments,
    add_method_arguments,
    check_device,
    config_from_args,
    with_rerank_k,
)
from cgisnet.io.errors import ConfigError, InputError
from cgisnet.retrieval.evaluate import PRESETS, EvaluateConfig
from cgisnet.scannetpr.config import BuildConfig

log = logging.getLogger(__name__)


def parse_frames(text: str) -> tuple[int, int | None, int]:
    """START:STOP[:STEP] (STOP exclusive and may be empty = to the end) → (start, stop, step)."""
    parts = text.split(":")
    try:
        if len(parts) not in (2, 3):
            raise ValueError
        start = int(parts[0]) if parts[0] else 0
        stop = int(parts[1]) if parts[1] else None
        step = int(parts[2]) if len(parts) == 3 and parts[2] else 1
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--frames expects START:STOP[:STEP] (e.g. 0:300:30), got {text!r}"
        ) from None
    if start < 0 or step < 1 or (stop is not None and stop <= start):
        raise argparse.ArgumentTypeError(f"--frames {text}: need 0 <= START < STOP and STEP >= 1")
    return start, stop, step


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--database", type=Path, required=True, help="place database folder")
    add_method_arguments(parser)
    what = parser.add_mutually_exclusive_group(required=True)
    what.add_argument("--cloud", type=Path, nargs="+", help="cloud PLY file(s) to look up")
    what.add_argument(
        "--image", type=Path, nargs="+", help="colour image(s) to look up (an image method)"
    )
    what.add_argument("--scan", type=Path, help="a scan folder (ScanNet layout) to take frames of")
    parser.add_argument("--frames", type=parse_frames, help="START:STOP[:STEP] of --scan")
    parser.add_argument("--crop", choices=("official", "visible"), default="official")
    parser.add_argument(
        "--build-config", type=Path, help="crop settings from a build's config.json"
    )
    parser.add_argument("-k", type=int, default=5, help="places per query (default 5)")
    parser.add_argument(
        "--rerank",
        type=int,
        metavar="K",
        help="re-rank the top K by registration and give the query's pose (the same as "
        "--set rerank.k=K)",
    )
    parser.add_argument(
        "--json", type=Path, help="write every query's places and pose to this JSON file"
    )
    add_config_arguments(parser, PRESETS, "default")


def _crop_config(args: argparse.Namespace) -> BuildConfig:
    if args.build_config is None:
        return BuildConfig(crop=args.crop)
    from cgisnet.io.config import resolve_config

    return resolve_config(BuildConfig, BuildConfig(), args.build_config)


def _check_inputs(args: argparse.Namespace, reads: str, method: str) -> None:
    """An image method takes --image, a cloud method --cloud or --scan: say so before any work."""
    if reads == "images" and args.image is None:
        raise ConfigError(f"{method!r} reads colour images: give --image FILE [FILE ...]")
    if reads != "images" and args.image is not None:
        raise ConfigError(f"{method!r} reads clouds: give --cloud or --scan, not --image")


def run(args: argparse.Namespace) -> int:
    from cgisnet.io.cloud import read_cloud_ply
    from cgisnet.io.images import read_rgb_image
    from cgisnet.query.queries import QueryCloud, QueryImage, format_matches, scan_frame_clouds
    from cgisnet.query.recognizer import PlaceRecognizer
    from cgisnet.retrieval.describer import describer_input

    cfg = config_from_args(args, EvaluateConfig, PRESETS)
    check_device(args.device)
    if args.scan is not None and args.frames is None:
        raise ConfigError("--scan needs --frames START:STOP[:STEP]")
    if args.k < 1:
        raise ConfigError(f"-k must be >= 1, got {args.k}")
    recognizer = PlaceRecognizer.from_paths(args.method, args.database, args.device)
    _check_inputs(args, describer_input(recognizer.describer), recognizer.describer.name)
    queries: list[QueryCloud] | list[QueryImage]
    if args.image is not None:
        queries = [QueryImage(str(p), read_rgb_image(p)) for p in args.image]
    elif args.cloud is not None:
        queries = [QueryCloud(str(p), read_cloud_ply(p)) for p in args.cloud]
    else:
        queries, _ = scan_frame_clouds(args.scan, args.frames, _crop_config(args))
        if not queries:
            raise InputError(f"{args.scan}: no usable frame in the range")
    if args.rerank is not None:
        cfg = with_rerank_k(cfg, args.rerank)
    if cfg.rerank.k > 0:
        return _locate(args, cfg, recognizer, queries)
    tables = []
    for start in range(0, len(queries), cfg.batch_size):
        batch = queries[start : start + cfg.batch_size]
        inputs = [q.image if isinstance(q, QueryImage) else q.cloud for q in batch]
        found = recognizer.query(inputs, args.k, [q.key for q in batch])
        tables += [format_matches(q, m) for q, m in zip(batch, found, strict=True)]
    print("\n\n".join(tables))
    if args.json is not None:
        from cgisnet.io.jsonio import write_json

        write_json(args.json, {"queries": [{"key": q.key} for q in queries]})
    return 0


def _locate(args, cfg, recognizer, queries) -> int:
    """Re-rank by registration and print (and write) each query's pose."""
    from cgisnet.io.jsonio import write_json
    from cgisnet.query.locate import Locator
    from cgisnet.query.queries import QueryImage, format_located

    if queries and isinstance(queries[0], QueryImage):
        raise ConfigError("re-ranking registers clouds: give --cloud or --scan, not --image")
    locator = Locator(recognizer, args.database, cfg.rerank)
    out, tables = [], []
    for start in range(0, len(queries), cfg.batch_size):
        batch = queries[start : start + cfg.batch_size]
        found = locator.locate([q.cloud for q in batch], args.k, [q.key for q in batch])
        tables += [format_located(q, f) for q, f in zip(batch, found, strict=True)]
        out += [{"key": q.key, **f.to_json()} for q, f in zip(batch, found, strict=True)]
    print("\n\n".join(tables))
    if args.json is not None:
        write_json(
            args.json,
            {
                "rerank_k": cfg.rerank.k,
                "trusted_score": locator.threshold,
                "database_keypoints": locator.source,
                "queries": out,
            },
        )
        print(f"poses -> {args.json}")
    return 0
