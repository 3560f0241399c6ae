"""The point baselines' keyframe clouds: what the CGiS authors fed PointNetVLAD and MinkLoc3D
(4,096 points, geometry only) and indoor DH3D (8,192 points with colour), one of each per keyframe.

- `authors_points4096` is the authors' generator (docs/data-format.md, `points4096/`): the
  reconstruction moved into the camera frame and cropped to the axis-aligned box of the
  back-projected depth map (the official recipe's first crop, no sphere); a 0.04 m grid made
  finer or coarser by `adaptive_grid`; a uniform random 4,096 without replacement. Camera-frame
  metres, not zero-meaned, not scaled, as the authors stored them. Where the authors dropped a
  frame (fewer than 4,096 points in its box, or after the finest grid), the grid's points are
  padded to 4,096 with random duplicates instead: every method then has the same keyframes
  (database and queries). Only a box without a single point gives no cloud.
- `dh3d_points8192` is DH3D's fixed-size rule applied to the keyframe's stored cloud (zero-meaned,
  with colour): the 8,192 points nearest its centroid, shuffled; fewer points are padded with
  random duplicates.

Every random draw is seeded by the keyframe id (`io.hashing.key_seed`), so a rebuild writes the
same bytes. The Oxford-style normalisation (zero mean, scaled into [-1, 1]) is not applied here:
it is an option of the describer that reads these clouds.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cgisnet.geometry import Intrinsics
from cgisnet.geometry.grid import grid_subsample
from cgisnet.io.cloud import Cloud
from cgisnet.io.hashing import key_seed
from cgisnet.io.layout import POINT_KINDS, BuildLayout, keyframe_id
from cgisnet.io.ply import XYZ_RGB_FIELDS, write_ply
from cgisnet.scannetpr.crop import camera_points_in_box, depth_aabb, squared_distance_to
from cgisnet.scannetpr.frames import FrameOutcome, ScanFrames

log = logging.getLogger(__name__)

POINTS4096 = 4096
POINTS8192 = 8192
FIRST_GRID_M = 0.04
FINER_GRIDS_M = (0.02, 0.01, 0.005, 0.0025, 0.00125)
"""Tried in turn while the grid leaves at most 4,096 points (the authors' list)."""
COARSER_GRIDS_M = (0.05, 0.06, 0.07, 0.08, 0.09, 0.10)
"""Tried in turn while the grid leaves at least 3 x 4,096 points (the authors' list)."""
SEED_POINTS4096 = 4096
SEED_POINTS8192 = 8192
"""The `key_seed` seeds of the two kinds' draws: one keyframe's two clouds draw independently."""

XYZ_FIELDS = XYZ_RGB_FIELDS[:3]
_COMMENTS = {
    "points4096": "cgisnet points4096: the authors' PointNetVLAD / MinkLoc3D input, camera frame "
    "(x right, y down, z forward), metres, not zero-meaned, not scaled",
    "points8192": "cgisnet points8192: indoor DH3D's input, the keyframe cloud's frame (camera "
    "frame minus centroid_camera), metres",
}


@dataclass(frozen=True)
class Points4096:
    """One keyframe's 4,096-point cloud, or why it has none."""

    xyz: np.ndarray | None
    """(4096, 3) float32 camera-frame metres, in the random draw's order (padded: the grid's
    points in grid order, then the duplicates); None when refused."""
    box_points: int
    """Reconstruction points in the depth box (before the grid)."""
    grid_m: float | None
    """The grid cell the adaptive rule settled on (None when refused before the grid)."""
    refused: str | None = None
    """Why there is no cloud: no depth box, or not a single point in it."""
    padded: int | None = None
    """The distinct points the cloud holds (fewer than 4,096: the rest are duplicates of them);
    None when it was not padded."""


def adaptive_grid(points: np.ndarray, target: int = POINTS4096) -> tuple[np.ndarray, float]:
    """(grid points float32, cell) by the authors' rule: grid at 0.04 m; if that leaves fewer than
    `target` points, regrid with the `FINER_GRIDS_M` in turn until more than `target` remain (or
    the list ends); otherwise, while at least 3 x `target` remain (their `int(n / target) - 1 > 1`),
    regrid with the `COARSER_GRIDS_M` in turn (or until the list ends). Each grid is made from
    `points`, not from the previous grid."""
    cell = FIRST_GRID_M
    sub = grid_subsample(points, cell)[0]
    if len(sub) < target:
        for cell in FINER_GRIDS_M:  # the last cell tried is the one returned
            sub = grid_subsample(points, cell)[0]
            if len(sub) > target:
                break
    else:
        for coarser in COARSER_GRIDS_M:
            if len(sub) < 3 * target:
                break
            cell, sub = coarser, grid_subsample(points, coarser)[0]
    return sub, cell


def depth_box_points(
    xyz_world: np.ndarray,
    pose: np.ndarray,
    depth_m: np.ndarray | None,
    intr: Intrinsics,
    depth_max_m: float | None = None,
) -> np.ndarray | None:
    """(B, 3) float64 camera-frame points of the reconstruction `xyz_world` inside the camera-frame
    box of the back-projected `depth_m` (H, W metres, 0 = missing, matching `intr`; `pose`
    camera-to-world): the official recipe's first crop (`crop.depth_aabb`,
    `crop.camera_points_in_box`), no sphere. `depth_max_m` is the box's far limit (None = none,
    as the authors' Open3D defaults). None when no pixel has depth."""
    box = None if depth_m is None else depth_aabb(depth_m, intr, depth_max_m)
    if box is None:
        return None
    return camera_points_in_box(xyz_world, pose, *box)[1]


def authors_points4096(box_points: np.ndarray | None, key: str) -> Points4096:
    """The authors' 4,096-point cloud (module docstring) of a frame's depth-box points
    (`depth_box_points`; None: no depth box), the draws seeded by `key`.

    The box points always go through `adaptive_grid`; with fewer than 4,096 of them it tries
    every finer cell and ends at the finest (1.25 mm, which merges only points that nearly
    coincide). More than 4,096 grid points: a uniform random 4,096 without replacement; exactly
    4,096: as they are; fewer (the authors dropped such a frame): every grid point in grid order,
    then 4,096 − n duplicates drawn uniformly with replacement (`padded` = n). Refused only when
    there is no depth box or not a single point in it (nothing to pad)."""
    if box_points is None:
        return Points4096(None, 0, None, "no pixel with depth: no depth box")
    if len(box_points) == 0:
        return Points4096(None, 0, None, "no reconstruction point in the depth box")
    # float32 before the grid, as the authors' grid subsampling took it
    sub, cell = adaptive_grid(np.asarray(box_points, np.float32))
    rng = np.random.default_rng(key_seed(key, SEED_POINTS4096))
    padded = None
    if len(sub) > POINTS4096:  # exactly 4,096 are kept in grid order, as the authors did
        sub = sub[rng.choice(len(sub), POINTS4096, replace=False)]
    elif len(sub) < POINTS4096:
        padded = len(sub)
        extra = rng.choice(padded, POINTS4096 - padded, replace=True)
        sub = np.concatenate([sub, sub[extra]])
    return Points4096(np.ascontiguousarray(sub, np.float32), len(box_points), cell, padded=padded)


def dh3d_points8192(
    xyz: np.ndarray, rgb: np.ndarray, key: str, target: int = POINTS8192
) -> tuple[np.ndarray, np.ndarray]:
    """DH3D's fixed-size cloud of a keyframe cloud (`xyz` (N, 3), `rgb` (N, 3) uint8), seeded by
    `key`: more than `target` points → the `target` nearest the centroid (mean of `xyz`; equal
    distances keep the cloud's order), shuffled; otherwise the cloud in its order followed by
    `target - N` duplicates drawn uniformly with replacement. DH3D's radius outlier filter is left
    out (on 4 cm grid clouds it removes almost nothing)."""
    xyz, rgb = np.asarray(xyz, np.float32), np.asarray(rgb, np.uint8)
    n = len(xyz)
    if n == 0 or np.shape(xyz) != (n, 3) or np.shape(rgb) != (n, 3):
        raise ValueError(f"need a non-empty cloud, got xyz {np.shape(xyz)}, rgb {np.shape(rgb)}")
    rng = np.random.default_rng(key_seed(key, SEED_POINTS8192))
    if n > target:
        points = xyz.astype(np.float64)
        nearest = np.argsort(squared_distance_to(points, points.mean(axis=0)), kind="stable")
        keep = nearest[:target][rng.permutation(target)]
    else:
        keep = np.concatenate([np.arange(n), rng.choice(n, target - n, replace=True)])
    return xyz[keep], rgb[keep]


def points_vertices(xyz: np.ndarray, rgb: np.ndarray | None = None) -> np.ndarray:
    """The structured vertex array of a points file: x y z float32 (+ red green blue uint8)."""
    fields = XYZ_FIELDS if rgb is None else XYZ_RGB_FIELDS
    data = np.empty(len(xyz), np.dtype(list(fields)))
    for k, name in enumerate("xyz"):
        data[name] = np.asarray(xyz, np.float32)[:, k]
    if rgb is not None:
        for k, name in enumerate(("red", "green", "blue")):
            data[name] = np.asarray(rgb, np.uint8)[:, k]
    return data


def write_points_ply(
    path: Path, kind: str, xyz: np.ndarray, rgb: np.ndarray | None, comments: list[str]
) -> int:
    """Write one points file atomically; its size in bytes."""
    write_ply(path, points_vertices(xyz, rgb), None, [_COMMENTS[kind], *comments])
    return path.stat().st_size


def keep_baseline_clouds(
    folders: dict[str, Path | None], frames: ScanFrames, cut: FrameOutcome, cloud: Cloud
) -> dict:
    """Write a keyframe's baseline clouds into the scan's (partial) folders ({kind: folder}; None
    = that kind is not made); its entry fields. `cut` is the keyframe's outcome (pose, depth),
    `cloud` its stored cloud (what DH3D's rule resamples). Raises OSError only on writing."""
    scan_id = frames.scan.scan_id
    key = keyframe_id(scan_id, cut.frame)
    entry: dict = {kind: None for kind in POINT_KINDS}
    if folders.get("points4096") is not None:
        box = cut.cloud.box_points_camera  # the official recipe's own first crop
        if box is None:
            box = depth_box_points(
                frames.xyz, cut.pose, cut.depth_m, frames.depth_camera, frames.cfg.depth_max_m
            )
        made = authors_points4096(box, key)
        if made.xyz is None:
            log.warning("%s has no 4,096-point cloud: %s", key, made.refused)
            entry["points4096_detail"] = made.refused
        else:
            comments = [f"grid_m {made.grid_m!r}"]
            if made.padded is not None:
                log.info("%s: 4,096-point cloud padded from %d points", key, made.padded)
                comments.append(f"padded_from {made.padded}")
            target = folders["points4096"] / f"{cut.frame:06d}.ply"
            size = write_points_ply(target, "points4096", made.xyz, None, comments)
            entry.update(
                points4096=BuildLayout.points_rel("points4096", scan_id, cut.frame),
                points4096_bytes=size,
                points4096_grid_m=made.grid_m,
            )
            if made.padded is not None:
                entry["points4096_padded"] = made.padded
    if folders.get("points8192") is not None:
        xyz, rgb = dh3d_points8192(cloud.xyz, cloud.rgb, key)
        comments = []
        if cloud.centroid_camera is not None:
            c = [float(v) for v in cloud.centroid_camera]
            comments.append(f"centroid_camera {c[0]!r} {c[1]!r} {c[2]!r}")
        target = folders["points8192"] / f"{cut.frame:06d}.ply"
        entry.update(
            points8192=BuildLayout.points_rel("points8192", scan_id, cut.frame),
            points8192_bytes=write_points_ply(target, "points8192", xyz, rgb, comments),
        )
    return entry
