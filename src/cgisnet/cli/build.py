"""`cgisnet build`: ScanNet scans (or the authors' ScanNetPR release) → the place-recognition dataset."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from cgisnet.cli.options import add_config_arguments, config_from_args
from cgisnet.io.errors import ConfigError
from cgisnet.scannetpr.config import PRESETS, BuildConfig
from cgisnet.scannetpr.pipeline import run_build
from cgisnet.scannetpr.summary import format_summary

log = logging.getLogger(__name__)


def _shard(text: str) -> tuple[int, int]:
    try:
        i, n = (int(v) for v in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--shard expects i/n (e.g. 0/4), got {text!r}") from None
    if not (n >= 1 and 0 <= i < n):
        raise argparse.ArgumentTypeError(f"--shard {text}: need 0 <= i < n")
    return i, n


def _split_of(text: str) -> tuple[str, str]:
    scan, sep, split = text.partition("=")
    if not sep or not scan or not split:
        raise argparse.ArgumentTypeError(f"--split-of expects SCAN=SPLIT, got {text!r}")
    return scan, split


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--scans",
        type=Path,
        required=True,
        help="ScanNet root (scans/, scans_test/, split lists), a folder of scan folders, one scan "
        "folder, or the authors' ScanNetPR release",
    )
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument(
        "--split",
        help="comma-separated splits to build (default: all found; "
        "train,val,test, plus 'unsplit' for scans in no list)",
    )
    parser.add_argument(
        "--split-of",
        type=_split_of,
        action="append",
        default=[],
        metavar="SCAN=SPLIT",
        help="put one scan in a split (repeatable)",
    )
    parser.add_argument("--workers", type=int, default=1, help="processes for the per-scan step")
    parser.add_argument(
        "--shard",
        type=_shard,
        default=(0, 1),
        metavar="i/n",
        help="build only every n-th scan starting at i (for a cluster); the shard "
        "that finds all scans done writes the manifest",
    )
    parser.add_argument("--overwrite", action="store_true", help="rebuild even what is up to date")
    parser.add_argument(
        "--release-centroids",
        choices=("error", "camera"),
        default="error",
        help="release without input_pcd/: stop (default) or use camera centres",
    )
    parser.add_argument("--strict", action="store_true", help="exit 1 if any scan failed")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_config_arguments(parser, PRESETS, "official")


def run(args: argparse.Namespace) -> int:
    cfg = config_from_args(args, BuildConfig, PRESETS)
    if args.workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {args.workers}")
    splits = None if not args.split else [s.strip() for s in args.split.split(",") if s.strip()]
    report = run_build(
        args.scans,
        args.out,
        cfg,
        selected_splits=splits,
        split_of=dict(args.split_of),
        workers=args.workers,
        shard=args.shard,
        overwrite=args.overwrite,
        progress=not args.no_progress,
        release_centroids=args.release_centroids,
    )
    print(format_summary(report, args.out))
    if args.strict and report.complete and report.manifest["summary"]["scans_failed"]:
        return 1
    return 0
