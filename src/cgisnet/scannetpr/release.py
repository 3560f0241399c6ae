"""Reading the authors' released ScanNetPR folder (docs/paper.md E.5, choice 8) into our records.

Release layout per scan: `scans/<scan>/input_pcd_0mean/<scan>_<i>_sub.ply` (keyframe clouds,
camera frame, zero-meaned; properties x y z float32, red green blue uint8, class int32),
`scans/<scan>/input_pcd/<scan>_<i>_sub.ply` (the same clouds before zero-meaning; not listed in the
README and maybe absent from the Drive copy), `scans/<scan>/pose/<i>.txt` and `scans/<scan>/<scan>.txt`,
and, where the release has them, the colour frames `scans/<scan>/color/<i>.jpg`: a keyframe's
`image` is that file (absolute path, left where it is, checked to decode), else null (counted in
`images_unreadable`, with why in `image_detail`).

A keyframe's place position is the world centroid of its *un-meaned* cloud mapped by pose i
(docs/paper.md F.2). Without `input_pcd/` that position cannot be recovered — the zero-meaned files keep only
the shape — so the 2 m / 4 m pairs, the 3 m database and the success rule cannot be reproduced.
Then the reader stops with that explanation, unless `centroid_fallback="camera"` asks it to use the
camera centre instead (an approximation, recorded per keyframe as `centroid_source`).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
from tqdm import tqdm

from cgisnet.geometry import is_valid_pose, transform_points
from cgisnet.io.artifacts import RECORD_FORMAT
from cgisnet.io.cloud import read_cloud_ply
from cgisnet.io.errors import FormatError, InputError
from cgisnet.io.hashing import stable_hash
from cgisnet.io.images import read_rgb_image
from cgisnet.io.jsonio import read_json_or_none, write_json
from cgisnet.io.layout import BuildLayout
from cgisnet.scannetpr.clouds import is_up_to_date
from cgisnet.scannetpr.config import BuildConfig
from cgisnet.scannetpr.fingerprint import tree_fingerprint
from cgisnet.scannetpr.frames import INPUT_ERRORS, SKIP_INVALID_POSE
from cgisnet.scannetpr.keyframes import Decision

log = logging.getLogger(__name__)

MEANED_DIR = "input_pcd_0mean"
UNMEANED_DIR = "input_pcd"
SUFFIX = "_sub.ply"


class ReleaseError(InputError):
    """The release folder lacks what is needed to recover the place positions."""


def release_frames(scan_dir: Path) -> dict[int, Path]:
    """Frame id → zero-meaned cloud file of one release scan (ids parsed from the names)."""
    scan_id = scan_dir.name
    prefix = f"{scan_id}_"
    frames = {}
    for path in sorted((scan_dir / MEANED_DIR).glob(f"{prefix}*{SUFFIX}")):
        middle = path.name[len(prefix) : -len(SUFFIX)]
        if not middle.isdigit():
            raise FormatError(path, "file name", f"{prefix}<frame id>{SUFFIX}", path.name)
        frames[int(middle)] = path
    return dict(sorted(frames.items()))


def release_image(scan_dir: Path, frame: int) -> dict:
    """A release keyframe's image fields: `color/<frame>.jpg` (absolute) when it is there and
    decodes, else `image` null and `image_detail` saying why."""
    path = scan_dir / "color" / f"{int(frame)}.jpg"
    try:
        read_rgb_image(path)
        size = path.stat().st_size
    except INPUT_ERRORS as exc:
        return {"image": None, "image_detail": f"{type(exc).__name__}: {exc}"}
    return {"image": path.as_posix(), "image_bytes": size}


def read_release_scan(
    scan_dir: Path, centroid_fallback: str = "error", keyframe_images: bool = True
) -> dict:
    """One release scan as a keyframes record (`recipe = "release"`, clouds and colour images
    left where they are; with `keyframe_images` off, no image is looked for)."""
    from cgisnet.scannet import read_pose, scene_id_of

    scan_dir = Path(scan_dir).resolve()
    scan_id = scan_dir.name
    frames = release_frames(scan_dir)
    has_unmeaned = (scan_dir / UNMEANED_DIR).is_dir()
    if not has_unmeaned and centroid_fallback != "camera":
        raise ReleaseError(
            f"{scan_dir}: no {UNMEANED_DIR}/ folder. The place position of a keyframe is the world "
            f"centroid of its un-meaned cloud ({UNMEANED_DIR}/<scan>_<i>_sub.ply) mapped by "
            f"pose/<i>.txt; the zero-meaned {MEANED_DIR}/ files keep only the shape, so the 2 m/4 m "
            "training pairs, the 3 m database and the 3 m success rule cannot be recovered. To "
            f"make {UNMEANED_DIR}/: run the official generator's first step (the per-frame "
            "sub-maps of datasets/ScannetTriple.py, docs/paper.md E.2) on the raw ScanNet scans, "
            "or build from the raw scans with `cgisnet build --scans SCANNET_ROOT` (which makes "
            "the clouds and their positions itself); or pass --release-centroids camera to use "
            "camera centres instead (an approximation)."
        )
    if frames and not (scan_dir / "pose").is_dir():
        raise ReleaseError(
            f"{scan_dir}: no pose/ folder. A keyframe's world position is its cloud's centroid "
            "mapped by pose/<i>.txt (the camera-to-world matrix of frame i); copy the scan's "
            "pose/ folder from ScanNet's export (SensReader's output of <scan>.sens) into it"
        )
    decisions, keyframes = [], []
    any_label = False
    for frame, meaned_path in frames.items():
        pose = read_pose(scan_dir, frame)
        if not is_valid_pose(pose):
            decisions.append(Decision(frame, False, SKIP_INVALID_POSE))
            continue
        meaned = read_cloud_ply(meaned_path)
        any_label = any_label or bool(np.any(meaned.label != 0))
        unmeaned_path = scan_dir / UNMEANED_DIR / meaned_path.name
        if has_unmeaned:
            if not unmeaned_path.is_file():
                raise FormatError(
                    unmeaned_path, "file", f"the un-meaned twin of {meaned_path.name}"
                )
            centroid_cam = read_cloud_ply(unmeaned_path).xyz.astype(np.float64).mean(axis=0)
            centroid_world = transform_points(pose, centroid_cam[None])[0]
            source = UNMEANED_DIR
        else:
            centroid_cam, centroid_world, source = None, pose[:3, 3].copy(), "camera_centre"
        decisions.append(Decision(frame, True, "release"))
        keyframes.append(
            {
                "index": len(keyframes),
                "frame": frame,
                "cloud": meaned_path.as_posix(),
                "pose": pose,
                "camera_centre": pose[:3, 3],
                "centroid_world": centroid_world,
                "centroid_camera": centroid_cam,
                "centroid_source": source,
                "num_points": len(meaned.xyz),
                "recipe": "release",
                **(release_image(scan_dir, frame) if keyframe_images else {"image": None}),
            }
        )
    unreadable = sum("image_detail" in k for k in keyframes)
    if unreadable:
        log.warning("release scan %s: %d keyframe(s) without a colour image", scan_id, unreadable)
    skipped = {SKIP_INVALID_POSE: len(decisions) - len(keyframes)} if decisions != [] else {}
    return {
        "format": RECORD_FORMAT,
        "scan": scan_id,
        "scene": scene_id_of(scan_id),
        "source": "scannetpr-release",
        "status": "ok",
        "recipe": "release",
        "has_labels": any_label,
        "num_frames": len(frames),
        "candidates": [d.to_json() for d in decisions],
        "keyframes": keyframes,
        "skipped": {k: v for k, v in skipped.items() if v},
        "images_unreadable": unreadable,
    }


def import_release_scans(
    dirs: dict[str, Path],
    out: Path,
    cfg: BuildConfig,
    overwrite: bool = False,
    centroid_fallback: str = "error",
    progress: bool = True,
) -> list[str]:
    """Write a record per release scan (skipping current ones); returns the scans (re)written.

    A scan missing its `input_pcd/` stops the import (ReleaseError) unless `centroid_fallback`
    is "camera"; any other unreadable scan gets a `failed` record naming why.
    """
    config_hash = stable_hash(cfg.crop_dict())
    written = []
    for scan_id, scan_dir in tqdm(sorted(dirs.items()), desc="read release", disable=not progress):
        fingerprint = tree_fingerprint([scan_dir])
        marker = BuildLayout(out).scan_record(scan_id)
        if not overwrite and is_up_to_date(
            read_json_or_none(marker), out, config_hash, fingerprint
        ):
            continue
        try:
            record = read_release_scan(scan_dir, centroid_fallback, cfg.keyframe_images)
        except ReleaseError:
            raise
        except INPUT_ERRORS as exc:
            log.warning("release scan %s failed: %s", scan_id, exc)
            record = {
                "format": RECORD_FORMAT,
                "scan": scan_id,
                "status": "failed",
                "error": f"{type(exc).__name__}: {exc}",
                "keyframes": [],
                "candidates": [],
            }
        record.update(config_hash=config_hash, inputs=fingerprint)
        write_json(marker, record)
        written.append(scan_id)
    return written
