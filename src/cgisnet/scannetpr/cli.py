"""`cgisnet build`: ScanNet scans (or the authors' ScanNetPR release) → the place-recognition dataset."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from cgisnet.io.config import add_config_arguments, config_from_args
from cgisnet.io.errors import ConfigError
from cgisnet.scannet.label_audit import UNMAPPED_WARN_FRACTION
from cgisnet.scannetpr.config import BuildConfig
from cgisnet.scannetpr.pipeline import BuildReport, run_build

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


PRESETS = {"official": BuildConfig(), "visible": BuildConfig(crop="visible")}
"""The authors' generator (SPEC E.2-E.4, F.1), and the true-view crop (SPEC Part 3 item 1)."""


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


def format_summary(report: BuildReport, out: Path) -> str:
    if not report.complete:
        return (
            f"shard done: {len(report.built)} scan(s) built, {len(report.up_to_date)} up to date; "
            f"{len(report.pending)} scan(s) of other shards pending (the manifest is written by the "
            "run that finds every scan done)"
        )
    summary = report.manifest["summary"]
    lines = []
    if report.nothing_to_do:
        lines.append(f"build is up to date, nothing to do: {out / 'manifest.json'}")
    else:
        lines.append(
            f"built {len(report.built)} scan(s) ({len(report.up_to_date)} already up to date), "
            f"wrote {len(report.written)} split-level file(s): {out / 'manifest.json'}"
        )
    lines.append(
        f"{'split':<10}{'scans':>7}{'ok':>6}{'keyframes':>11}{'database':>10}{'queries':>9}"
    )
    for split, c in summary["splits"].items():
        lines.append(
            f"{split:<10}{c['scans']:>7}{c['scans_ok']:>6}{c['keyframes']:>11}"
            f"{c['database']:>10}{c['queries']:>9}"
        )
    skipped = summary["frames_skipped"]
    if skipped:
        lines.append(
            "candidate frames not kept: "
            + ", ".join(f"{k} {v}" for k, v in sorted(skipped.items()))
        )
    for scan, why in sorted(summary["scans_failed"].items()):
        lines.append(f"scan failed: {scan}: {why}")
    lines.extend(_unused_input_lines(summary))
    for split, ids in report.manifest["missing_scans"].items():
        lines.append(
            f"split {split}: {len(ids)} listed scan(s) not found, e.g. {', '.join(ids[:3])}"
        )
    return "\n".join(lines)


def _unused_input_lines(summary: dict) -> list[str]:
    """What was read but not used: unmapped labels, unlabelled scans, NaN vertices, keyframe
    colour images that do not read, keyframes refused a 4,096-point cloud; and the keyframes whose
    4,096-point cloud is padded with duplicates."""
    lines = []
    unmapped = summary.get("labels_unmapped", {})
    if unmapped:
        lines.append(
            f"labelled points whose label maps to nothing (ignored): "
            f"{summary['unmapped_label_points']} in {len(unmapped)} scan(s)"
        )
    for scan, n in sorted(unmapped.items()):
        if n["unmapped_points"] > UNMAPPED_WARN_FRACTION * n["labelled_points"]:
            lines.append(
                f"warning: {scan}: {n['unmapped_points']} of {n['labelled_points']} labelled "
                "points map to nothing (see its record's 'labels')"
            )
    for scan, why in sorted(summary.get("scans_unlabelled", {}).items()):
        lines.append(f"scan unlabelled: {scan}: {why}")
    nonfinite = summary.get("nonfinite_vertices", {})
    if nonfinite:
        lines.append(
            f"mesh vertices with NaN/inf coordinates dropped: {sum(nonfinite.values())} in "
            f"{len(nonfinite)} scan(s): "
            + ", ".join(f"{s} {n}" for s, n in sorted(nonfinite.items()))
        )
    unreadable = summary.get("images_unreadable", {})
    if unreadable:
        lines.append(
            f"keyframes kept without a colour image (unreadable; see 'image_detail' in the "
            f"scan's record): {sum(unreadable.values())} in {len(unreadable)} scan(s): "
            + ", ".join(f"{s} {n}" for s, n in sorted(unreadable.items()))
        )
    refused = summary.get("points4096_refused", {})
    if refused:
        lines.append(
            f"keyframes without a 4,096-point cloud (no point in the depth box; see "
            f"'points4096_detail' in the scan's record): {sum(refused.values())} in "
            f"{len(refused)} scan(s): " + ", ".join(f"{s} {n}" for s, n in sorted(refused.items()))
        )
    padded = summary.get("points4096_padded", {})
    if padded:
        lines.append(
            f"keyframes whose 4,096-point cloud is padded with duplicates (fewer than 4,096 points "
            f"in the depth box or after the finest grid; see 'points4096_padded' in the scan's "
            f"record): {sum(padded.values())} in {len(padded)} scan(s): "
            + ", ".join(f"{s} {n}" for s, n in sorted(padded.items()))
        )
    return lines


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
