"""The per-scan step: candidate frames → crops → keyframe selection → cloud PLYs + keyframes.json.

A pure function of (scan folder, config): the same inputs give the same bytes. Clouds are written
to `clouds/.<scan>.partial/` and renamed to `clouds/<scan>/`; `scans/<scan>/keyframes.json` is
written last and is the step's done-marker, so a build killed at any moment redoes at most the scans
that were in flight. Bad input never raises out of `build_scan`: a scan that cannot be read at all
gets a `failed` record naming why; a bad frame is skipped and recorded with its reason.
"""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

import numpy as np

from cgisnet.build.artifacts import read_json_or_none, tree_fingerprint, write_json
from cgisnet.build.config import BuildConfig, stable_hash
from cgisnet.build.crop import FrameCloud, crop_frame
from cgisnet.build.keyframes import (
    SKIP_CORRUPT_FRAME,
    SKIP_EMPTY_CROP,
    SKIP_INVALID_POSE,
    Decision,
    KeyframeSelector,
    candidate_frames,
)
from cgisnet.build.ply import write_cloud_ply
from cgisnet.geometry import Intrinsics, is_valid_pose
from cgisnet.scannet.splits import scene_id_of

log = logging.getLogger(__name__)

RECORD_FORMAT = "cgisnet.build.keyframes/1"


class OutputError(OSError):
    """Writing the build's own output failed (disk full, permissions): never recorded as a scan
    failure, because it says nothing about the scan; it stops the build."""


def record_path(out: Path, scan_id: str) -> Path:
    return out / "scans" / scan_id / "keyframes.json"


def cloud_relpath(scan_id: str, frame: int) -> str:
    return f"clouds/{scan_id}/{frame:06d}.ply"


def scan_inputs(scan_dir: Path, label_map_path: Path | None) -> list[Path]:
    """What the per-scan step reads (its fingerprint covers these)."""
    return [scan_dir] + ([label_map_path] if label_map_path is not None else [])


def is_up_to_date(record: dict | None, out: Path, config_hash: str, fingerprint: str) -> bool:
    """A record is current if it was made with this config from these inputs and its clouds exist."""
    if not record or record.get("format") != RECORD_FORMAT:
        return False
    if record.get("config_hash") != config_hash or record.get("inputs") != fingerprint:
        return False
    return all((out / kf["cloud"]).is_file() for kf in record.get("keyframes", []))


def build_scan(
    scan_dir: Path, out: Path, cfg: BuildConfig, label_map_path: Path | None, force: bool = False
) -> dict:
    """Build (or find up to date) one scan's keyframes; returns its record plus `"built": bool`."""
    scan_dir, out = Path(scan_dir), Path(out)
    scan_id = scan_dir.name
    config_hash = stable_hash(cfg.crop_dict())
    fingerprint = tree_fingerprint(scan_inputs(scan_dir, label_map_path))
    marker = record_path(out, scan_id)
    existing = read_json_or_none(marker)
    if not force and is_up_to_date(existing, out, config_hash, fingerprint):
        return {**existing, "built": False}
    record = {
        "format": RECORD_FORMAT,
        "scan": scan_id,
        "scene": scene_id_of(scan_id),
        "config_hash": config_hash,
        "inputs": fingerprint,
        "recipe": cfg.crop,
        "frame_step": cfg.frame_step,
    }
    partial = out / "clouds" / f".{scan_id}.partial"
    final = out / "clouds" / scan_id
    shutil.rmtree(partial, ignore_errors=True)
    partial.mkdir(parents=True)
    try:
        record.update(_build_into(scan_dir, partial, cfg, label_map_path))
        record["status"] = "ok"
    except (OutputError, MemoryError):  # the machine's problem, not the scan's: stop
        raise
    except Exception as exc:  # a scan that cannot be read is reported, never fatal for the build
        log.warning("scan %s failed: %s", scan_id, exc)
        record.update(status="failed", error=f"{type(exc).__name__}: {exc}", keyframes=[])
        record.setdefault("candidates", [])
        shutil.rmtree(partial, ignore_errors=True)
        partial.mkdir(parents=True)
    shutil.rmtree(final, ignore_errors=True)
    partial.rename(final)
    write_json(marker, record)  # last: the done-marker
    return {**record, "built": True}


def _build_into(scan_dir: Path, cloud_dir: Path, cfg: BuildConfig, label_map_path) -> dict:
    from cgisnet.scannet import Scan  # the only package that knows ScanNet's formats

    scan = Scan(scan_dir, label_map_path)
    info = {"scene": scan.scene_id, "source": scan.source}
    try:
        ids, poses = scan.poses()
    except Exception as exc:
        raise RuntimeError(f"no poses: {exc}") from exc
    if len(ids) == 0:
        raise RuntimeError(f"no frames in {scan_dir}")
    try:
        recon = scan.reconstruction(cfg.reconstruction)
    except Exception as exc:
        raise RuntimeError(f"no reconstruction ({cfg.reconstruction} resolution): {exc}") from exc
    if len(recon.xyz) == 0:
        raise RuntimeError("the reconstruction has no vertices")
    labels = (
        np.zeros(len(recon.xyz), np.int32)
        if recon.nyu40 is None
        else np.asarray(recon.nyu40, np.int32)
    )
    xyz = np.ascontiguousarray(recon.xyz)  # float32 as read: half the bytes to scan per frame
    depth_camera = _depth_camera(scan)
    pose_of = {int(i): p for i, p in zip(ids, poses, strict=True)}
    candidates = candidate_frames(list(pose_of), cfg.frame_step)
    selector = KeyframeSelector(cfg)
    decisions: list[Decision] = []
    keyframes: list[dict] = []
    for frame in candidates:
        pose = np.asarray(pose_of[frame], np.float64)
        if not is_valid_pose(pose):
            decisions.append(Decision(frame, False, SKIP_INVALID_POSE))
            continue
        try:
            depth_m = _depth_m(scan, frame)
        except Exception as exc:
            log.warning("scan %s frame %d skipped: %s", scan_dir.name, frame, exc)
            decisions.append(Decision(frame, False, SKIP_CORRUPT_FRAME, detail=str(exc)))
            continue
        intr = _intrinsics_for(depth_camera, depth_m.shape)
        cloud = crop_frame(xyz, recon.rgb, labels, pose, depth_m, intr, cfg)
        if cloud is None:
            decisions.append(Decision(frame, False, SKIP_EMPTY_CROP))
            continue
        decision = selector.consider(frame, pose, cloud.centroid_world)
        decisions.append(decision)
        if decision.keyframe:
            keyframes.append(_write_keyframe(cloud_dir, scan_dir.name, frame, pose, cloud, cfg))
            keyframes[-1]["index"] = len(keyframes) - 1
    skipped: dict[str, int] = {}
    for d in decisions:
        if not d.keyframe:
            skipped[d.reason] = skipped.get(d.reason, 0) + 1
    return {
        **info,
        "has_labels": recon.nyu40 is not None,
        "num_frames": len(ids),
        "num_reconstruction_points": len(xyz),
        "candidates": [d.to_json() for d in decisions],
        "keyframes": keyframes,
        "skipped": skipped,
    }


def _depth_m(scan, frame: int) -> np.ndarray:
    """Depth (metres, float32, 0 = missing) of one frame; raises on a corrupt or missing file."""
    if scan.source == "export":  # depth only: no need to decode the colour image
        from cgisnet.scannet import read_depth_mm

        depth = read_depth_mm(scan.scan_dir, frame).astype(np.float32) / np.float32(1000.0)
    else:
        depth = np.asarray(scan.frame(frame).depth_m)
    if depth.ndim != 2 or depth.size == 0:
        raise ValueError(f"frame {frame}: depth has shape {depth.shape}, expected (H, W)")
    return depth


def _depth_camera(scan) -> Intrinsics:
    """The depth camera; if the scan's first depth image is unreadable (so its size is unknown),
    the intrinsic files alone (each frame is then rescaled to its own size)."""
    try:
        return scan.depth_intrinsics
    except Exception as exc:
        from cgisnet.scannet import read_intrinsics

        log.debug("%s: depth camera from intrinsic files only (%s)", scan.scan_id, exc)
        try:
            return read_intrinsics(scan.scan_dir)[1]
        except Exception as exc2:
            raise RuntimeError(f"no depth camera: {exc2}") from exc2


def _intrinsics_for(intr: Intrinsics, shape: tuple[int, int]) -> Intrinsics:
    """The depth camera at the depth map's actual resolution (a resized export is rescaled)."""
    height, width = shape
    if (intr.width, intr.height) == (width, height):
        return intr
    return intr.scaled(width, height)


def _write_keyframe(
    cloud_dir: Path, scan_id: str, frame: int, pose: np.ndarray, cloud: FrameCloud, cfg
) -> dict:
    rel = cloud_relpath(scan_id, frame)
    zero_mean = (cloud.points_camera.astype(np.float64) - cloud.centroid_camera).astype(np.float32)
    try:
        write_cloud_ply(
            cloud_dir / Path(rel).name, zero_mean, cloud.rgb, cloud.label, cloud.centroid_camera
        )
    except OSError as exc:
        raise OutputError(f"cannot write {cloud_dir / Path(rel).name}: {exc}") from exc
    return {
        "frame": frame,
        "cloud": rel,
        "pose": pose,
        "camera_centre": pose[:3, 3],
        "centroid_world": cloud.centroid_world,
        "centroid_camera": cloud.centroid_camera,
        "num_points": len(cloud.points_camera),
        "num_first_crop": cloud.num_first_crop,
        "num_sphere": cloud.num_sphere,
        "recipe": cfg.crop,
    }
