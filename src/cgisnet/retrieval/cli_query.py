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
import dataclasses
import logging
from pathlib import Path

import numpy as np

from cgisnet.io.cloud import Cloud
from cgisnet.io.config import add_config_arguments, config_from_args
from cgisnet.io.errors import ConfigError, InputError
from cgisnet.scannetpr.config import BuildConfig

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class QueryCloud:
    """A cloud to look up, with what is known of where it was taken."""

    key: str
    """Its name: a PLY path, or `<scan>/<frame>` for a frame of a scan."""
    cloud: Cloud
    """Camera-frame, zero-meaned cloud (as the builder stores keyframes)."""
    scan: str | None = None
    """The scan it comes from, if known."""
    centroid_world: np.ndarray | None = None
    """(3,) world centroid of the cloud, if its pose is known."""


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


def scan_frame_clouds(
    scan_dir: str | Path, frames: tuple[int, int | None, int], cfg: BuildConfig | None = None
) -> tuple[list[QueryCloud], dict[str, int]]:
    """The keyframe-style clouds of a scan's frames in range(start, stop, step) that exist, cut
    exactly as the builder cuts keyframes (`scannetpr.frames`). Returns the clouds and the count
    of skipped frames by reason. `cfg` = BuildConfig defaults."""
    from cgisnet.scannetpr.frames import ScanFrames, stored_cloud

    cfg = BuildConfig() if cfg is None else cfg
    scan = ScanFrames.open(scan_dir, cfg)
    start, stop, step = frames
    ids = [i for i in sorted(scan.poses) if i >= start and (stop is None or i < stop)]
    ids = [i for i in ids if (i - start) % step == 0]
    if not ids:
        raise InputError(f"{scan_dir}: no frames in {start}:{stop if stop is not None else ''}")
    scan_id = scan.scan.scan_id
    out: list[QueryCloud] = []
    skipped: dict[str, int] = {}
    for i in ids:  # one frame's crop at a time: each is a vectorised pass over the reconstruction
        cut = scan.cut(i)
        if cut.cloud is None:
            skipped[cut.skip] = skipped.get(cut.skip, 0) + 1
            continue
        key = f"{scan_id}/{i}"
        out.append(QueryCloud(key, stored_cloud(cut.cloud), scan_id, cut.cloud.centroid_world))
    for reason, count in skipped.items():
        log.warning("%s: %d frame(s) skipped (%s)", scan_id, count, reason)
    return out, skipped


@dataclasses.dataclass(frozen=True)
class QueryImage:
    """A colour image to look up (for a method that reads images)."""

    key: str
    """Its path."""
    image: np.ndarray
    """(H, W, 3) uint8 RGB."""
    scan: str | None = None
    centroid_world: np.ndarray | None = None


def _what(query: QueryCloud | QueryImage) -> str:
    if isinstance(query, QueryImage):
        return f"{query.image.shape[1]} x {query.image.shape[0]} image"
    return f"{len(query.cloud.xyz)} points"


def format_matches(query: QueryCloud | QueryImage, matches: list) -> str:
    """A table of one query's matches: rank, distance, key, scan, frame, centroid (and, when the
    query's own position is known, the metres between the two places if they share a scan)."""
    where = ""
    if query.centroid_world is not None:
        where = ", centroid " + " ".join(f"{v:.2f}" for v in query.centroid_world)
    show_m = query.centroid_world is not None
    rows = [["rank", "distance", "key", "scan", "frame", "centroid_world"]]
    rows[0] += ["place_m"] if show_m else []
    for m in matches:
        meta = m.metadata
        c = meta.get("centroid_world")
        row = [
            str(m.rank),
            f"{m.distance:.4f}",
            str(meta.get("key", m.index)),
            str(meta.get("scan", "-")),
            str(meta.get("frame", "-")),
            " ".join(f"{v:6.2f}" for v in c) if c is not None else "-",
        ]
        if show_m:
            same = c is not None and meta.get("scan") == query.scan
            row.append(
                f"{np.linalg.norm(np.asarray(c) - query.centroid_world):.2f}" if same else "-"
            )
        rows.append(row)
    widths = [max(len(r[j]) for r in rows) for j in range(len(rows[0]))]
    right = {0, 1, 4, 6}  # numbers are right-aligned
    lines = [f"query {query.key} ({_what(query)}{where})"]
    for r in rows:
        cells = [
            v.rjust(w) if j in right else v.ljust(w)
            for j, (v, w) in enumerate(zip(r, widths, strict=True))
        ]
        lines.append("  ".join(cells).rstrip())
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from cgisnet.retrieval.cli_evaluate import PRESETS, add_method_arguments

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
    from cgisnet.retrieval.cli_evaluate import PRESETS, EvaluateConfig, check_device
    from cgisnet.retrieval.describer import describer_input
    from cgisnet.retrieval.recognizer import PlaceRecognizer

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
    tables = []
    for start in range(0, len(queries), cfg.batch_size):
        batch = queries[start : start + cfg.batch_size]
        inputs = [q.image if isinstance(q, QueryImage) else q.cloud for q in batch]
        found = recognizer.query(inputs, args.k, [q.key for q in batch])
        tables += [format_matches(q, m) for q, m in zip(batch, found, strict=True)]
    print("\n\n".join(tables))
    return 0
