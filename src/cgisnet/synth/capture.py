"""One scan of a synthetic scene: lighting, trajectory, frames, meshes and annotations, written
through `cgisnet.scannet`'s writers into a ScanNet scan folder."""

from __future__ import annotations

import hashlib
import json
import logging
import shutil
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cgisnet.io.atomic import atomic_write_text
from cgisnet.io.errors import OutputExistsError
from cgisnet.io.jsonio import read_json_or_none
from cgisnet.scannet import (
    ScanInfo,
    SensHeader,
    write_aggregation,
    write_frame,
    write_info,
    write_intrinsics,
    write_labels_ply,
    write_mesh_ply,
    write_segs,
    write_sens,
)
from cgisnet.synth import annotate
from cgisnet.synth.catalogue import NYU40_PALETTE
from cgisnet.synth.config import SynthConfig
from cgisnet.synth.layout import generate_layout
from cgisnet.synth.primitives import apply_rotation, mesh_parts
from cgisnet.synth.render import camera_rays, cast, render_color
from cgisnet.synth.rescan import draw_lighting, rescan_layout, scan_transform
from cgisnet.synth.room_layout import RoomLayout
from cgisnet.synth.rooms import ROOM_TYPES
from cgisnet.synth.sensor import color_image, depth_image_mm
from cgisnet.synth.texture import Lighting, shade
from cgisnet.synth.trajectory import plan_trajectory, smooth_noise
from cgisnet.synth.variation import exposure_drift, scan_frames, trajectory_style, vary_lighting

log = logging.getLogger(__name__)

MARKER = ".synth_complete.json"
"""Written last into a finished scan folder; holds the scan's statistics."""
IN_PROGRESS = ".synth_in_progress"
"""Written first into a scan folder being generated (removed when it is finished)."""


@dataclass(frozen=True)
class ScanJob:
    """What to generate: scan `scan_index` of scene `scene_index`."""

    scan_id: str
    scene_index: int
    scan_index: int
    room_type: str
    split: str
    style: int = 0
    """Colour scheme of the scene (0 .. styles_per_room_type - 1)."""

    @property
    def folder(self) -> str:
        """`scans_test` for test scans (no annotations, as ScanNet), else `scans`."""
        return "scans_test" if self.split == "test" else "scans"


def scene_layout(cfg: SynthConfig, scene_index: int, room_type: str, style: int = 0) -> RoomLayout:
    """The scene's reference layout (scan 00), from the scene's own seed; its colours from the
    world's scheme `style` of its room type."""
    style_seed = zlib.crc32(f"{cfg.seed}/{room_type}/{style}".encode())
    return generate_layout(
        room_type,
        np.random.default_rng([cfg.seed, scene_index, 0]),
        style_seed,
        colour_jitter=cfg.room_colour_jitter,
        size_jitter=cfg.furniture_size_jitter,
        variation_seed=zlib.crc32(f"{cfg.seed}/room/{scene_index}".encode()),
        room_size_spread=cfg.room_size_spread,
    )


class _Renderer:
    """Renders frame i of a scan; frame noise comes from a per-frame seed, so the export and the
    `.sens` file of one scan hold identical frames."""

    def __init__(self, cfg: SynthConfig, layout: RoomLayout, light: Lighting, frame_seed: int):
        self.cfg, self.light, self.frame_seed = cfg, light, frame_seed
        self.table = layout.part_table()
        self.color_cam, self.depth_cam = cfg.color_intrinsics, cfg.depth_intrinsics
        self.rays_c, self.rays_d = camera_rays(self.color_cam), camera_rays(self.depth_cam)
        self.shared = self.color_cam == self.depth_cam

    def __call__(self, i: int, pose_room: np.ndarray, exposure: float | np.ndarray):
        cfg, rng = self.cfg, np.random.default_rng([self.frame_seed, i])
        hits_d = cast(self.table, pose_room, self.depth_cam, self.rays_d)
        hits_c = hits_d if self.shared else cast(self.table, pose_room, self.color_cam, self.rays_c)
        rgb = render_color(self.table, self.light, pose_room, hits_c)
        color = color_image(rgb, rng, cfg.color_noise_std, exposure)
        depth = depth_image_mm(
            hits_d.z_m,
            hits_d.part,
            self.table["kind"],
            rng,
            cfg.depth_noise_per_m2,
            cfg.depth_min_m,
            cfg.depth_max_m,
            cfg.depth_hole_fraction,
            cfg.depth_edge_px,
            self.table["albedo"],
            cfg.depth_dark_dropout,
            cfg.depth_shiny_dropout,
            cfg.depth_far_dropout,
        )
        return color, depth


def _write_mesh(
    scan_dir: Path, name: str, mesh, table, light, to_scan
) -> tuple[np.ndarray, np.ndarray]:
    rgb = shade(
        table, light, mesh.part, mesh.local, mesh.axis, mesh.positive, mesh.world, mesh.normal_world
    )
    rgb = np.clip(np.rint(rgb * 255), 0, 255).astype(np.uint8)
    xyz = (apply_rotation(to_scan[:3, :3], mesh.world.astype(np.float64)) + to_scan[:3, 3]).astype(
        np.float32
    )
    write_mesh_ply(scan_dir / name, xyz, rgb, mesh.faces)
    return xyz, rgb


def _write_annotations(
    scan_dir: Path, scan_id: str, meshes, table, categories, annotated, cfg
) -> int:
    names = (
        ("_vh_clean.segs.json", "_vh_clean.aggregation.json"),
        ("_vh_clean_2.0.010000.segs.json", ".aggregation.json"),
    )
    counts = []
    for (segs_name, agg_name), mesh in zip(names, meshes, strict=True):
        seg = annotate.segment(mesh, table, cfg.segment_size_m)
        groups = annotate.object_groups(seg, table["object"][mesh.part], categories, annotated)
        write_segs(scan_dir / f"{scan_id}{segs_name}", scan_id, seg, annotate.SEGS_PARAMS)
        segments_file = f"scannet.{scan_id}{segs_name}"
        write_aggregation(
            scan_dir / f"{scan_id}{agg_name}", f"scannet.{scan_id}", groups, segments_file
        )
        counts.append(len(groups))
    return counts[0]


def _write_frames(
    cfg: SynthConfig, scan_dir: Path, render: _Renderer, poses_room, poses, exposure
) -> int:
    """Render and write the frames: the export (every `export_frame_skip`-th frame, named by its
    index) and/or the `.sens` file (every frame). Returns the number of exported frames."""
    num = len(poses)
    export = cfg.format in ("export", "both")
    exported = range(0, num, cfg.export_frame_skip) if export else range(0)

    def frames(indices) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        for i in indices:
            gain = exposure[i] if exposure.ndim == 2 else float(exposure[i])
            color, depth = render(i, poses_room[i], gain)
            if export and i % cfg.export_frame_skip == 0:
                write_frame(
                    scan_dir, i, color, depth, poses[i], cfg.jpeg_quality, png_compress_level=1
                )
            yield poses[i], color, depth

    if cfg.format in ("sens", "both"):
        header = SensHeader.from_intrinsics(render.color_cam, render.depth_cam, "cgisnet-synth")
        write_sens(scan_dir / f"{scan_dir.name}.sens", header, frames(range(num)), cfg.jpeg_quality)
    else:
        for _ in frames(exported):
            pass
    if export:
        write_intrinsics(scan_dir, render.color_cam, render.depth_cam)
    return len(exported)


def generate_scan(cfg: SynthConfig, job: ScanJob, root: Path) -> dict:
    """Generate and write one scan folder; returns its statistics (also saved in the marker)."""
    scan_dir = root / job.folder / job.scan_id
    if scan_dir.exists():
        # Only ever delete what this generator wrote (never a real scan in a ScanNet folder).
        if not ((scan_dir / MARKER).is_file() or (scan_dir / IN_PROGRESS).is_file()):
            raise OutputExistsError(
                f"{scan_dir} exists and was not written by cgisnet synth; refusing to replace it"
            )
        shutil.rmtree(scan_dir)  # a half-written scan of an interrupted run, or an overwrite
    scan_dir.mkdir(parents=True)
    (scan_dir / IN_PROGRESS).write_text("")
    rng = np.random.default_rng([cfg.seed, job.scene_index, job.scan_index + 1])
    layout, changes = scene_layout(cfg, job.scene_index, job.room_type, job.style), []
    if job.scan_index > 0:
        layout, changes = rescan_layout(layout, rng, cfg.rescan_move_m)
    scene, scan = job.scene_index, job.scan_index
    light = vary_lighting(draw_lighting(layout, rng), layout.size_m, cfg, scene, scan)
    to_scan = scan_transform(rng, cfg.rescan_offset_m)
    num = scan_frames(cfg, scene, scan)
    style = trajectory_style(cfg, scene, scan)
    poses_room, valid = plan_trajectory(
        layout,
        rng,
        num,
        cfg.walk_speed_m_s * style.speed,
        cfg.invalid_pose_fraction,
        style.height_m,
        style.pitch_deg,
        style.look_around,
    )
    exposure = exposure_drift(cfg, scene, scan, 1.0 + 0.03 * smooth_noise(rng, num, 30.0))
    frame_seed = int(rng.integers(1 << 62))
    categories = layout.categories()
    annotated = annotate.choose_annotated(categories, rng, cfg.unannotated_fraction)

    poses = np.einsum("ij,njk->nik", to_scan, poses_room)
    poses[~valid] = -np.inf  # lost tracking: the whole matrix is -inf, as in ScanNet
    render = _Renderer(cfg, layout, light, frame_seed)
    exported = _write_frames(cfg, scan_dir, render, poses_room, poses, exposure)
    log.debug("%s: %d frames rendered", job.scan_id, num if cfg.format != "export" else exported)

    table = render.table
    hi, lo = mesh_parts(table, cfg.mesh_spacing_m), mesh_parts(table, cfg.low_mesh_spacing_m)
    _write_mesh(scan_dir, f"{job.scan_id}_vh_clean.ply", hi, table, light, to_scan)
    lo_xyz, _ = _write_mesh(scan_dir, f"{job.scan_id}_vh_clean_2.ply", lo, table, light, to_scan)
    objects = 0
    if job.split != "test":
        objects = _write_annotations(
            scan_dir, job.scan_id, (hi, lo), table, categories, annotated, cfg
        )
        labels = annotate.vertex_labels(table["object"][lo.part], categories, annotated)
        write_labels_ply(
            scan_dir / f"{job.scan_id}_vh_clean_2.labels.ply",
            lo_xyz,
            NYU40_PALETTE[labels],
            labels,
            lo.faces,
        )
    info = ScanInfo(
        render.color_cam.width,
        render.color_cam.height,
        render.depth_cam.width,
        render.depth_cam.height,
        render.color_cam,
        render.depth_cam,
        np.eye(4),
        np.linalg.inv(to_scan),
        num,
        num,
        0,
        ROOM_TYPES[job.room_type].scene_type,
    )
    write_info(scan_dir / f"{job.scan_id}.txt", info)
    labelled = [c for c, a in zip(categories, annotated, strict=True) if a and job.split != "test"]
    stats = {
        "scan_id": job.scan_id,
        "split": job.split,
        "frames": num,
        "exported_frames": exported,
        "invalid_frames": int((~valid).sum()),
        "mesh_vertices": len(hi.world),
        "low_mesh_vertices": len(lo.world),
        "objects": sum(c is not None for c in categories),
        "annotated_objects": objects,
        "category_counts": {c: labelled.count(c) for c in sorted(set(labelled))},
        "changes": changes,
        "config_digest": config_digest(cfg),
    }
    atomic_write_text(scan_dir / MARKER, json.dumps(stats, indent=1, sort_keys=True) + "\n")
    (scan_dir / IN_PROGRESS).unlink()
    return stats


def config_digest(cfg: SynthConfig) -> str:
    """A short hash of everything that decides a world's bytes (a finished scan is reused only
    by a run with the same digest)."""
    return hashlib.sha256(json.dumps(cfg.to_dict(), sort_keys=True).encode()).hexdigest()[:16]


def read_marker(scan_dir: Path) -> dict | None:
    """A finished scan's statistics, or None if the scan is absent or unfinished."""
    return read_json_or_none(scan_dir / MARKER)
