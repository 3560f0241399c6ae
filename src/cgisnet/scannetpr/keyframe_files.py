"""What the per-scan step writes for one frame into the scan's partial folders: its cloud PLY,
and for a keyframe its colour image and its point-baseline clouds; each returns the record entry's
fields. A failed write raises `OutputError` (the machine's problem, not the scan's)."""

from __future__ import annotations

import logging
import os
import re
from pathlib import Path

from cgisnet.io.atomic import atomic_write_bytes
from cgisnet.io.cloud import write_cloud_ply
from cgisnet.io.errors import OutputExistsError, ResourceError
from cgisnet.io.layout import BuildLayout
from cgisnet.scannetpr.baseline_clouds import keep_baseline_clouds as baseline_clouds
from cgisnet.scannetpr.config import BuildConfig
from cgisnet.scannetpr.frames import INPUT_ERRORS, FrameOutcome, ScanFrames, stored_cloud

log = logging.getLogger(__name__)


class OutputError(ResourceError):
    """Writing the build's own output failed (disk full, permissions): never recorded as a scan
    failure, because it says nothing about the scan; it stops the build (in one line)."""


def keep_image(image_dir: Path | None, scan, frame: int) -> dict:
    """Copy a keyframe's colour image into the scan's (partial) image folder (`Scan.color_image`:
    the source's JPEG, else a lossless PNG); its entry fields. A colour image that is missing or
    does not decode leaves the keyframe without one, said in `image_detail`. No folder: the
    build keeps no images."""
    if image_dir is None:
        return {"image": None}
    try:
        data, suffix = scan.color_image(frame)  # only keyframes' colour is ever read
    except INPUT_ERRORS as exc:
        log.warning(
            "scan %s keyframe %d kept without its colour image: %s", scan.scan_id, frame, exc
        )
        return {"image": None, "image_detail": f"{type(exc).__name__}: {exc}"}
    rel = BuildLayout.image_rel(scan.scan_id, frame, suffix)
    target = image_dir / Path(rel).name
    try:
        atomic_write_bytes(target, data)
    except OSError as exc:
        raise OutputError(f"cannot write {target}: {exc}") from exc
    return {"image": rel, "image_bytes": len(data)}


def keep_baseline_clouds(
    folders: dict[str, Path | None], frames: ScanFrames, cut: FrameOutcome
) -> dict:
    """A keyframe's point-baseline clouds (`baseline_clouds.keep_baseline_clouds`); a failed
    write stops the build (OutputError), as for its cloud."""
    try:
        return baseline_clouds(folders, frames, cut, stored_cloud(cut.cloud))
    except OSError as exc:
        raise OutputError(
            f"cannot write the baseline clouds of {frames.scan.scan_id} frame {cut.frame}: {exc}"
        ) from exc


def write_cloud(
    cloud_dir: Path, scan_id: str, cut: FrameOutcome, cfg: BuildConfig, keyframe: bool
) -> dict:
    """Write a frame's cloud into the scan's (partial) cloud folder; its record entry."""
    rel = (BuildLayout.cloud_rel if keyframe else BuildLayout.frame_cloud_rel)(scan_id, cut.frame)
    crop, cloud = cut.cloud, stored_cloud(cut.cloud)
    target = cloud_dir / Path(rel).relative_to(f"clouds/{scan_id}")
    try:
        write_cloud_ply(target, cloud.xyz, cloud.rgb, cloud.label, cloud.centroid_camera)
        size = target.stat().st_size  # recorded: a cloud of another size is not this one
    except OSError as exc:
        raise OutputError(f"cannot write {target}: {exc}") from exc
    if not keyframe:
        return {
            "frame": cut.frame,
            "cloud": rel,
            "bytes": size,
            "num_points": len(crop.points_camera),
        }
    return {
        "frame": cut.frame,
        "cloud": rel,
        "bytes": size,
        "pose": cut.pose,
        "camera_centre": cut.pose[:3, 3],
        "centroid_world": crop.centroid_world,
        "centroid_camera": crop.centroid_camera,
        "num_points": len(crop.points_camera),
        "num_first_crop": crop.num_first_crop,
        "num_sphere": crop.num_sphere,
        "recipe": cfg.crop,
    }


MADE_NAME = re.compile(r"(\d{6}\.(ply|jpg|png)|\.\d{6}\.(ply|jpg|png)\.[0-9a-f]{12}\.tmp)")
"""The names of the files the per-scan step writes (and of its atomic writes' temp files)."""


def check_made(final: Path) -> None:
    """Refuse to delete a scan's output folder holding what the builder does not write."""
    if final.is_symlink() or (final.exists() and not final.is_dir()):
        raise OutputExistsError(f"{final}: not a folder the build wrote (not replaced)")
    for parent, dirs, files in os.walk(final):
        here = Path(parent)
        for name in [*dirs, *files]:
            path = here / name
            made = (name == "frames" and here == final and path.is_dir()) or (
                name in files and MADE_NAME.fullmatch(name) and not path.is_symlink()
            )
            if not made:
                raise OutputExistsError(
                    f"{path}: not a file the build wrote, in {final}, which the build would "
                    "replace: move it out of the build folder and run the build again"
                )
