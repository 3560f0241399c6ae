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
import stat
from pathlib import Path

from cgisnet.io.artifacts import RECORD_FORMAT, check_scan_record
from cgisnet.io.cloud import write_cloud_ply
from cgisnet.io.errors import CgisnetError, FormatError
from cgisnet.io.hashing import stable_hash
from cgisnet.io.jsonio import read_json_or_none, write_json
from cgisnet.io.layout import BuildLayout
from cgisnet.scannet.label_audit import UNMAPPED_WARN_FRACTION, LabelAudit
from cgisnet.scannet.splits import scene_id_of
from cgisnet.scannetpr.config import BuildConfig
from cgisnet.scannetpr.fingerprint import tree_fingerprint
from cgisnet.scannetpr.frames import INPUT_ERRORS, FrameOutcome, ScanFrames, stored_cloud
from cgisnet.scannetpr.keyframes import Decision, KeyframeSelector, candidate_frames

log = logging.getLogger(__name__)


class OutputError(OSError):
    """Writing the build's own output failed (disk full, permissions): never recorded as a scan
    failure, because it says nothing about the scan; it stops the build."""


def scan_inputs(scan_dir: Path, label_map_path: Path | None) -> list[Path]:
    """What the per-scan step reads (its fingerprint covers these)."""
    return [scan_dir] + ([label_map_path] if label_map_path is not None else [])


def is_up_to_date(
    record: dict | None, out: Path, config_hash: str, fingerprint: str, frames: bool = False
) -> bool:
    """A record is current if it was made with this config from these inputs (and with or without
    the frame clouds, as asked now) and its clouds exist."""
    if not isinstance(record, dict) or record.get("format") != RECORD_FORMAT:
        return False
    try:  # a damaged record is not current: the scan is rebuilt, not a traceback
        check_scan_record(record, BuildLayout(out).root)
    except FormatError:
        return False
    if record.get("config_hash") != config_hash or record.get("inputs") != fingerprint:
        return False
    if bool(record.get("frames_written", False)) != frames:
        return False
    return not damaged_clouds(out, record)


def damaged_clouds(out: Path, record: dict) -> list[str]:
    """The clouds a record lists that are not on disk as written (missing, or of another size
    where the record carries it): a record may only be trusted when this is empty."""
    layout = BuildLayout(out)
    damaged = []
    entries = [record.get(k, []) for k in ("keyframes", "frames")]
    if not all(isinstance(e, list) for e in entries):
        return ["<keyframes / frames not lists>"]
    for entry in [*entries[0], *entries[1]]:
        cloud = entry.get("cloud") if isinstance(entry, dict) else None
        if not isinstance(cloud, str):
            damaged.append(repr(entry)[:60])
            continue
        try:
            info = layout.resolve(cloud).stat()
        except (OSError, CgisnetError):  # missing, or a path that escapes the build
            damaged.append(cloud)
            continue
        if not stat.S_ISREG(info.st_mode) or info.st_size != entry.get("bytes", info.st_size):
            damaged.append(cloud)
    return damaged


def build_scan(
    scan_dir: Path,
    out: Path,
    cfg: BuildConfig,
    label_map_path: Path | None,
    force: bool = False,
    frames: bool = False,
) -> dict:
    """Build (or find up to date) one scan's keyframes (and, with `frames`, the clouds of its
    other usable candidate frames); returns its record plus `"built": bool`."""
    scan_dir, layout = Path(scan_dir), BuildLayout(Path(out))
    scan_id = scan_dir.name
    config_hash = stable_hash(cfg.crop_dict())
    fingerprint = tree_fingerprint(scan_inputs(scan_dir, label_map_path))
    marker = layout.scan_record(scan_id)
    existing = read_json_or_none(marker)
    if not force and is_up_to_date(existing, layout.root, config_hash, fingerprint, frames):
        return {**existing, "built": False}
    record = {
        "format": RECORD_FORMAT,
        "scan": scan_id,
        "scene": scene_id_of(scan_id),
        "config_hash": config_hash,
        "inputs": fingerprint,
        "recipe": cfg.crop,
        "frame_step": cfg.frame_step,
        "frames_written": frames,
    }
    partial, final = layout.partial_clouds_dir(scan_id), layout.clouds_dir(scan_id)
    shutil.rmtree(partial, ignore_errors=True)
    partial.mkdir(parents=True)
    try:
        record.update(_build_into(scan_dir, partial, cfg, label_map_path, frames))
        record["status"] = "ok"
    except INPUT_ERRORS as exc:  # a scan that cannot be read is reported, never fatal for the build
        if isinstance(exc, OutputError):  # the machine's problem, not the scan's: stop
            raise
        log.warning("scan %s failed: %s", scan_id, exc)
        record.update(
            status="failed", error=f"{type(exc).__name__}: {exc}", keyframes=[], frames=[]
        )
        record.setdefault("candidates", [])
        shutil.rmtree(partial, ignore_errors=True)
        partial.mkdir(parents=True)
    shutil.rmtree(final, ignore_errors=True)
    partial.rename(final)
    write_json(marker, record)  # last: the done-marker
    return {**record, "built": True}


def _build_into(
    scan_dir: Path, cloud_dir: Path, cfg: BuildConfig, label_map_path, write_frames: bool
) -> dict:
    frames = ScanFrames.open(scan_dir, cfg, label_map_path)
    frames.label_audit.check_usable()  # labels that leave no ScanNet-20 point: refuse the scan
    _warn_about_labels(scan_dir.name, frames.label_audit)
    selector = KeyframeSelector(cfg)
    decisions: list[Decision] = []
    keyframes: list[dict] = []
    others: list[dict] = []
    for frame in candidate_frames(list(frames.poses), cfg.frame_step):
        cut = frames.cut(frame)
        if cut.cloud is None:
            decisions.append(Decision(frame, False, cut.skip, detail=cut.detail))
            continue
        decision = selector.consider(frame, cut.pose, cut.cloud.centroid_world)
        decisions.append(decision)
        if decision.keyframe:
            keyframes.append(_write_cloud(cloud_dir, scan_dir.name, cut, cfg, keyframe=True))
            keyframes[-1]["index"] = len(keyframes) - 1
        elif write_frames:
            others.append(_write_cloud(cloud_dir, scan_dir.name, cut, cfg, keyframe=False))
    skipped: dict[str, int] = {}
    for d in decisions:
        if not d.keyframe:
            skipped[d.reason] = skipped.get(d.reason, 0) + 1
    return {
        "scene": frames.scan.scene_id,
        "source": frames.scan.source,
        "has_labels": frames.has_labels,
        "labels": frames.label_audit.to_json(),
        "num_frames": len(frames.poses),
        "num_reconstruction_points": len(frames.xyz),
        "num_nonfinite_vertices": frames.nonfinite_vertices,
        "candidates": [d.to_json() for d in decisions],
        "keyframes": keyframes,
        "frames": others,
        "skipped": skipped,
    }


def _warn_about_labels(scan_id: str, audit: LabelAudit) -> None:
    if audit.unlabelled:
        log.warning("scan %s is unlabelled: %s", scan_id, audit.unlabelled)
    elif audit.unmapped_fraction > UNMAPPED_WARN_FRACTION:
        log.warning(
            "scan %s: %d of %d labelled points (%.0f %%) have labels that map to nothing in %s "
            "(e.g. %s); they are ignored",
            scan_id,
            audit.unmapped_points,
            audit.labelled_points,
            100 * audit.unmapped_fraction,
            (audit.table or audit.source).name,
            ", ".join(audit.unmapped_labels),
        )


def _write_cloud(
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
