"""The per-scan step: candidate frames → crops → keyframe selection → cloud PLYs (+ keyframe
colour images, + the point baselines' 4,096- and 8,192-point clouds) + keyframes.json.

A pure function of (scan folder, config): the same inputs give the same bytes. Clouds are written
to `clouds/.<scan>.partial/` and renamed to `clouds/<scan>/`, keyframe images and the baseline
clouds likewise through `images/.<scan>.partial/`, `points4096/.<scan>.partial/` and
`points8192/.<scan>.partial/`; `scans/<scan>/keyframes.json` is written last and is the step's
done-marker, so a build killed at any moment redoes at most the scans that were in flight. Bad
input never raises out of `build_scan`: a scan that cannot be read at all gets a `failed` record
naming why; a bad frame is skipped and recorded with its reason; a keyframe whose colour image
cannot be read keeps its cloud (the place is made from depth) and is recorded without an image;
one whose depth box holds fewer than 4,096 points gets a 4,096-point cloud padded with duplicates
(recorded and counted), one whose box holds none is recorded without one.
"""

from __future__ import annotations

import logging
import shutil
import stat
from pathlib import Path

from cgisnet.io.artifacts import RECORD_FORMAT
from cgisnet.io.errors import CgisnetError, FormatError, ResourceError
from cgisnet.io.hashing import stable_hash
from cgisnet.io.jsonio import read_json_or_none, write_json
from cgisnet.io.layout import POINT_KINDS, BuildLayout
from cgisnet.io.scan_record import check_scan_record
from cgisnet.scannet.label_audit import UNMAPPED_WARN_FRACTION, LabelAudit
from cgisnet.scannet.splits import scene_id_of
from cgisnet.scannetpr.config import BuildConfig
from cgisnet.scannetpr.fingerprint import tree_fingerprint
from cgisnet.scannetpr.frames import INPUT_ERRORS, ScanFrames
from cgisnet.scannetpr.keyframe_files import (
    OutputError,
    check_made,
    keep_baseline_clouds,
    keep_image,
    write_cloud,
)
from cgisnet.scannetpr.keyframes import Decision, KeyframeSelector, candidate_frames

log = logging.getLogger(__name__)


STORED_FILES = (
    ("cloud", "bytes"),
    ("image", "image_bytes"),
    ("points4096", "points4096_bytes"),
    ("points8192", "points8192_bytes"),
)
"""(path field, size field) of every file a record entry may list: a path is a string or null
(none kept), the size the file's as written."""


def scan_inputs(scan_dir: Path, label_map_path: Path | None) -> list[Path]:
    """What the per-scan step reads (its fingerprint covers these)."""
    return [scan_dir] + ([label_map_path] if label_map_path is not None else [])


def is_up_to_date(
    record: dict | None, out: Path, config_hash: str, fingerprint: str, frames: bool = False
) -> bool:
    """A record is current if it was made with this config from these inputs (and with or without
    the frame clouds, as asked now) by a builder that pads short 4,096-point clouds, and every
    file it lists exists as written."""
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
    if _made_before_padding(record):
        return False
    return not damaged_clouds(out, record)


def _made_before_padding(record: dict) -> bool:
    """A scan built before a keyframe with fewer than 4,096 box points got a padded 4,096-point
    cloud (such keyframes had none): built again. The release reader's records make no such
    clouds, and a failed scan none at all."""
    built = record.get("recipe") != "release" and record.get("status") == "ok"
    return built and "points4096_padded" not in record


def damaged_clouds(out: Path, record: dict) -> list[str]:
    """The files a record lists (`STORED_FILES`: clouds, keyframe images, baseline clouds) that
    are not on disk as written (missing, or of another size where the record carries it): a
    record may only be trusted when this is empty."""
    layout = BuildLayout(out)
    damaged = []
    entries = [record.get(k, []) for k in ("keyframes", "frames")]
    if not all(isinstance(e, list) for e in entries):
        return ["<keyframes / frames not lists>"]
    for entry in [*entries[0], *entries[1]]:
        if (
            not isinstance(entry, dict)
            or not isinstance(entry.get("cloud"), str)
            or not all(isinstance(entry.get(path), str | None) for path, _ in STORED_FILES)
        ):
            damaged.append(repr(entry)[:60])
            continue
        listed = [(entry[p], entry.get(b)) for p, b in STORED_FILES if entry.get(p) is not None]
        damaged.extend(rel for rel, size in listed if not _on_disk(layout, rel, size))
    return damaged


def _on_disk(layout: BuildLayout, rel: str, size) -> bool:
    """Whether `rel` is a regular file (of `size` bytes when the record carries it)."""
    try:
        info = layout.recorded(rel).stat()
    except (OSError, CgisnetError):  # missing
        return False
    return stat.S_ISREG(info.st_mode) and (size is None or info.st_size == size)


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
    folders = _output_folders(layout, scan_id, cfg)
    partials = {kind: partial for kind, (partial, _) in folders.items()}
    for partial in partials.values():
        _empty_folder(partial)
    try:
        record.update(_build_into(scan_dir, partials, cfg, label_map_path, frames))
        record["status"] = "ok"
    except INPUT_ERRORS as exc:  # a scan that cannot be read is reported, never fatal for the build
        if isinstance(exc, OutputError | ResourceError):  # the machine's problem: stop
            raise
        log.warning("scan %s failed: %s", scan_id, exc)
        record.update(
            status="failed",
            error=f"{type(exc).__name__}: {exc}",
            keyframes=[],
            frames=[],
            images_unreadable=0,
            points4096_refused=0,
            points4096_padded=0,
        )
        record.setdefault("candidates", [])
        for partial in partials.values():
            _empty_folder(partial)
    for partial, final in folders.values():  # (None: the kind is not kept, stale files removed)
        _move_into_place(partial, final)
    write_json(marker, record)  # last: the done-marker
    return {**record, "built": True}


def _output_folders(
    layout: BuildLayout, scan_id: str, cfg: BuildConfig
) -> dict[str, tuple[Path | None, Path]]:
    """{kind: (partial folder, or None when the build keeps none of that kind; final folder)} of
    the files the per-scan step writes, in the order they are moved into place (clouds last)."""
    return {
        "images": (
            layout.partial_images_dir(scan_id) if cfg.keyframe_images else None,
            layout.images_dir(scan_id),
        ),
        **{
            kind: (
                layout.partial_points_dir(kind, scan_id) if getattr(cfg, kind) else None,
                layout.points_dir(kind, scan_id),
            )
            for kind in POINT_KINDS
        },
        "clouds": (layout.partial_clouds_dir(scan_id), layout.clouds_dir(scan_id)),
    }


def _empty_folder(folder: Path | None) -> None:
    if folder is not None:
        shutil.rmtree(folder, ignore_errors=True)
        folder.mkdir(parents=True)


def _move_into_place(partial: Path | None, final: Path) -> None:
    """Replace `final` by the finished `partial` folder (or just remove it, for None). Only a
    folder of files the builder names is removed: anything else in it is refused, untouched."""
    check_made(final)
    shutil.rmtree(final, ignore_errors=True)
    if partial is not None:
        partial.rename(final)


def _build_into(
    scan_dir: Path,
    folders: dict[str, Path | None],
    cfg: BuildConfig,
    label_map_path,
    write_frames: bool,
) -> dict:
    """The scan's files into the partial `folders` (`_output_folders`); its record fields."""
    cloud_dir = folders["clouds"]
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
            keyframes.append(write_cloud(cloud_dir, scan_dir.name, cut, cfg, keyframe=True))
            keyframes[-1]["index"] = len(keyframes) - 1
            keyframes[-1].update(keep_image(folders["images"], frames.scan, frame))
            keyframes[-1].update(keep_baseline_clouds(folders, frames, cut))
        elif write_frames:
            others.append(write_cloud(cloud_dir, scan_dir.name, cut, cfg, keyframe=False))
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
        "images_unreadable": sum("image_detail" in k for k in keyframes),
        "points4096_refused": sum("points4096_detail" in k for k in keyframes),
        "points4096_padded": sum("points4096_padded" in k for k in keyframes),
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
