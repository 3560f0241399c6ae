"""Import a posed RGB-D sequence as a scan in ScanNet's export layout, with a fused reconstruction.

`OUT/<scan_id>/` gets `color/<i>.jpg`, `depth/<i>.png` (uint16 mm), `pose/<i>.txt`, `intrinsic/`,
the info file `<scan_id>.txt`, `<scan_id>_vh_clean.ply` (the fused cloud: vertices, no faces),
`<scan_id>_vh_clean_2.ply` (the same on a coarser grid) and, written last, `import.json` (source,
layout, per-frame source names, parameters, summary) — its presence marks a finished import.
Frames are renumbered 0..n-1 in sequence order; skipped frames are not written but are recorded with
their reason. There are no labels: an imported scan serves place recognition (stage 2, evaluation),
not segmentation training.
"""

from __future__ import annotations

import dataclasses
import logging
import re
import shutil
import time
from collections import Counter
from pathlib import Path

import numpy as np
from PIL import Image
from tqdm import tqdm

from cgisnet import scannet
from cgisnet.geometry import Intrinsics, invert_pose, is_valid_pose
from cgisnet.io.errors import FormatError
from cgisnet.rgbd.config import ImportConfig
from cgisnet.rgbd.fusion import FusedCloud, VoxelFusion
from cgisnet.rgbd.images import (
    FrameProblem,
    depth_to_mm,
    image_size,
    is_jpeg,
    read_color,
    read_depth_raw,
)
from cgisnet.rgbd.layouts import open_sequence
from cgisnet.rgbd.output import (
    ImportSummary,
    prepare_scan_dir,
    read_finished,
    write_json,
)
from cgisnet.rgbd.sequence import CameraSpec, RGBDSequence, SourceFrame, intrinsics_matrix

log = logging.getLogger(__name__)


SCANNET_SCAN_ID = re.compile(r"scene\d{4}_\d{2}")
MAX_SKIP_WARNINGS = (
    5  # then one line at the end: a ScanNet scan can lose tracking for 1000s of frames
)


def default_scan_id(source: Path) -> str:
    """`<source folder name>_00`: one scan of the space named after the folder — except a folder
    already named like a ScanNet scan (`scene0123_01`), which keeps its name."""
    name = Path(source).resolve().name
    return name if SCANNET_SCAN_ID.fullmatch(name) else f"{name}_00"


def _resolve_cameras(
    seq: RGBDSequence, config: ImportConfig, color_size: tuple, depth_size: tuple
) -> tuple[Intrinsics, Intrinsics, str]:
    """(colour, depth) intrinsics for the images' actual sizes, and where they came from."""
    depth_spec, color_spec = seq.depth_camera, seq.color_camera
    if config.intrinsics is not None:
        fx, fy, cx, cy = config.intrinsics[:4]
        size = None if len(config.intrinsics) == 4 else tuple(int(v) for v in config.intrinsics[4:])
        depth_spec, color_spec = (
            CameraSpec(intrinsics_matrix(fx, fy, cx, cy), size, "--intrinsics"),
            None,
        )
    elif depth_spec.is_default:
        log.warning(
            "%s: using the %s; pass --intrinsics for your camera", seq.root, depth_spec.origin
        )
    if color_spec is None:
        # One matrix for both cameras: it describes the depth image, rescaled for the colour one.
        color_spec = dataclasses.replace(depth_spec, size=depth_spec.size or depth_size)
    return color_spec.resolve(*color_size), depth_spec.resolve(*depth_size), depth_spec.origin


def _image_sizes(frames: list[SourceFrame]) -> dict[int, tuple]:
    """(colour size, depth size) per frame from the headers; frames that fail get a problem."""
    sizes: dict[int, tuple] = {}
    for i, f in enumerate(frames):
        if f.problem is not None:
            continue
        try:
            sizes[i] = (image_size(f.color_path, "color"), image_size(f.depth_path, "depth"))
        except FrameProblem as p:
            frames[i] = dataclasses.replace(f, problem=(p.kind, p.detail))
    return sizes


def _load_frame(f: SourceFrame, seq: RGBDSequence, color_size, depth_size):
    """(colour, depth mm, copy colour bytes?) or FrameProblem."""
    if f.problem is not None:
        raise FrameProblem(*f.problem)
    if f.pose is None or not is_valid_pose(f.pose):
        raise FrameProblem("invalid pose", f"{f.pose_source}: not a finite rigid 4x4 transform")
    color = read_color(f.color_path)
    if (color.shape[1], color.shape[0]) != color_size:
        found = f"{color.shape[1]}x{color.shape[0]}"
        raise FrameProblem("color size", f"{f.color_path}: {found}, expected {color_size}")
    raw = read_depth_raw(f.depth_path)
    if (raw.shape[1], raw.shape[0]) != depth_size:
        found = f"{raw.shape[1]}x{raw.shape[0]}"
        raise FrameProblem("depth size", f"{f.depth_path}: {found}, expected {depth_size}")
    depth_mm = depth_to_mm(raw, seq.depth_units_per_m, seq.depth_invalid_values)
    return color, depth_mm, _copyable_jpeg(f.color_path)


def _copyable_jpeg(path: Path) -> bool:
    if not is_jpeg(path):
        return False
    with Image.open(path) as img:
        return img.mode == "RGB"


def _rel(path: Path | None, root: Path) -> str | None:
    if path is None:
        return None
    try:
        return path.relative_to(root).as_posix()
    except ValueError:
        return str(path)


def import_rgbd(
    source: Path,
    out_root: Path,
    config: ImportConfig | None = None,
    overwrite: bool = False,
    progress: bool = True,
) -> ImportSummary:
    """Import the sequence at `source` into `out_root/<scan_id>/`; returns the summary.

    A complete earlier import (its `import.json` exists) is left alone unless `overwrite`; `progress` shows a bar over the frames.
    """
    t0 = time.perf_counter()
    config = ImportConfig() if config is None else config
    source = Path(source)
    scan_id = config.scan_id or default_scan_id(source)
    scan_dir = Path(out_root) / scan_id
    done = read_finished(scan_dir)
    if done is not None and not overwrite:
        summary = ImportSummary.from_json(scan_dir, done.get("summary", {}), already_done=True)
        log.info(summary.line())
        return summary

    seq = open_sequence(source, config.layout, config.tum_max_dt_s)
    frames = list(seq.frames[:: config.frame_step])
    sizes = _image_sizes(frames)
    if not sizes:
        _raise_no_frames(source, frames, Counter())
    # The sizes most frames have; a frame of another size is skipped (and says so).
    color_size = Counter(s[0] for s in sizes.values()).most_common(1)[0][0]
    depth_size = Counter(s[1] for s in sizes.values()).most_common(1)[0][0]
    color_intr, depth_intr, intr_origin = _resolve_cameras(seq, config, color_size, depth_size)

    prepare_scan_dir(scan_dir, source)
    fusion = VoxelFusion(config.fusion, depth_intr, color_intr, invert_pose(seq.color_to_depth))
    records, skipped, reasons = _import_frames(
        frames, seq, source, scan_dir, fusion, (color_size, depth_size), config, progress
    )
    if not records:
        shutil.rmtree(scan_dir)
        _raise_no_frames(source, frames, reasons)

    if len(skipped) > MAX_SKIP_WARNINGS:
        log.warning(
            "%d frames skipped in all (import.json lists each with its reason)", len(skipped)
        )
    fine = fusion.result()
    coarse = fine.subsampled(config.fusion.coarse_voxel_m)
    _write_scan_files(scan_dir, seq, color_intr, depth_intr, len(records), fine, coarse)
    summary = ImportSummary(
        scan_dir=scan_dir,
        layout=seq.layout,
        frames_imported=len(records),
        frames_skipped=len(skipped),
        skipped_by_reason=dict(reasons),
        fused_points=len(fine),
        coarse_points=len(coarse),
        bounds_min_m=fine.xyz.min(0).tolist() if len(fine) else [],
        bounds_max_m=fine.xyz.max(0).tolist() if len(fine) else [],
        seconds=round(time.perf_counter() - t0, 3),
    )
    if not len(fine):
        log.warning("%s: the fused reconstruction is empty (too few overlapping frames?)", scan_id)
    intrinsics = {
        "origin": intr_origin,
        "color": dataclasses.asdict(color_intr),
        "depth": dataclasses.asdict(depth_intr),
    }
    record = {
        "format": "cgisnet-rgbd-import",
        "version": 1,
        "source": str(source.resolve()),
        "layout": seq.layout,
        "scan_id": scan_id,
        "scene_id": scannet.scene_id_of(scan_id),
        "labels": None,
        "intrinsics": intrinsics,
        "depth_units_per_m": seq.depth_units_per_m,
        "config": dataclasses.asdict(config),
        "summary": summary.to_json(),
        "frames": records,
        "skipped": skipped,
    }
    write_json(scan_dir / "import.json", record)  # last: marks the import complete
    log.info(summary.line())
    return summary


def _import_frames(frames, seq, source: Path, scan_dir: Path, fusion, sizes, config, progress):
    """Write every usable frame into the scan and fuse it; (records, skipped, reasons)."""
    color_size, depth_size = sizes
    records, skipped, reasons = [], [], Counter()
    bar = tqdm(frames, desc=f"import {scan_dir.name}", unit="frame", disable=not progress)
    for f in bar:
        try:
            color, depth_mm, copy = _load_frame(f, seq, color_size, depth_size)
        except FrameProblem as p:
            reasons[p.kind] += 1
            skipped.append({"source": f.name, "reason": p.kind, "detail": p.detail})
            if len(skipped) <= MAX_SKIP_WARNINGS:
                log.warning("skipping frame %s: %s", f.name, p)
            continue
        i = len(records)
        # A source JPEG is copied byte for byte, so the colour round-trips exactly.
        jpeg = f.color_path.read_bytes() if copy else color
        scannet.write_frame(scan_dir, i, jpeg, depth_mm, f.pose, jpeg_quality=config.jpeg_quality)
        fusion.add_frame(depth_mm.astype(np.float32) / 1000.0, color, f.pose)
        records.append(
            {
                "index": i,
                "source": f.name,
                "color": _rel(f.color_path, source),
                "depth": _rel(f.depth_path, source),
                "pose": f.pose_source,
                "color_copied": copy,
                "timestamp_s": f.timestamp_s,
            }
        )
    bar.close()
    return records, skipped, reasons


def _write_scan_files(
    scan_dir: Path,
    seq: RGBDSequence,
    color_intr: Intrinsics,
    depth_intr: Intrinsics,
    num_frames: int,
    fine: FusedCloud,
    coarse: FusedCloud,
) -> None:
    """Everything but the frames: intrinsics, info file, the two reconstructions (no faces)."""
    scan_id = scan_dir.name
    scannet.write_intrinsics(scan_dir, color_intr, depth_intr)
    info = scannet.ScanInfo(
        color_width=color_intr.width,
        color_height=color_intr.height,
        depth_width=depth_intr.width,
        depth_height=depth_intr.height,
        color_intrinsics=color_intr,
        depth_intrinsics=depth_intr,
        color_to_depth=np.asarray(seq.color_to_depth, dtype=np.float64),
        num_color_frames=num_frames,
        num_depth_frames=num_frames,
    )
    scannet.write_info(scan_dir / f"{scan_id}.txt", info)
    scannet.write_mesh_ply(scan_dir / f"{scan_id}_vh_clean.ply", fine.xyz, fine.rgb)
    scannet.write_mesh_ply(scan_dir / f"{scan_id}_vh_clean_2.ply", coarse.xyz, coarse.rgb)


def _raise_no_frames(source: Path, frames: list[SourceFrame], reasons: Counter) -> None:
    if not reasons:
        reasons = Counter(f.problem[0] for f in frames if f.problem is not None)
    found = ", ".join(f"{n} {k}" for k, n in reasons.most_common()) or "no frames"
    raise FormatError(source, "frames", "at least one importable frame", found=found)
