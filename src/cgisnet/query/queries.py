"""What `cgisnet query` looks up: clouds, images, or a scan's frames cut as the builder cuts
keyframes, and the table of one query's matches."""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import numpy as np

from cgisnet.io.cloud import Cloud
from cgisnet.io.errors import InputError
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


def format_located(query: QueryCloud, located) -> str:
    """`format_matches` of the re-ranked places (with each one's descriptor rank and
    registration score), then the query's pose: where it is in the matched entry's world frame,
    its score and whether it is trusted, or why there is none."""
    lines = format_matches(query, located.matches).split("\n")
    extra = ["descriptor_rank  score"] + [
        f"{r:>15d}  {'-' if s is None else f'{s:.3f}':>5}"
        for r, s in zip(located.descriptor_rank, located.scores, strict=True)
    ]
    lines = [lines[0]] + [f"{a}  {b}" for a, b in zip(lines[1:], extra, strict=True)]
    pose = located.pose
    if pose.pose is None:
        lines.append(f"pose: none ({pose.reason})")
    else:
        where = located.matches[0].metadata.get("key", located.matches[0].index)
        t = " ".join(f"{v:.3f}" for v in pose.pose[:3, 3])
        lines.append(
            f"pose in the world frame of {where}: camera at {t} m, score {pose.score:.3f}, "
            f"{'trusted' if pose.trusted else 'not trusted'}"
        )
        lines += ["  " + " ".join(f"{v:9.5f}" for v in row) for row in pose.pose]
    return "\n".join(lines)
