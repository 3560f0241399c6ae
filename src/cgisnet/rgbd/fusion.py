"""Voxel fusion of posed RGB-D frames into a coloured point cloud.

Every frame's depth is back-projected, moved to the world by its pose and binned on a voxel grid of
`voxel_m` (origin at world 0, so every frame bins alike). Per voxel we keep the number of DISTINCT
frames that saw it, the sum of its points and the sum of their colours; the result is the mean point
and mean colour of every voxel seen by at least `min_views` frames. A depth outlier lands in a voxel
no other frame confirms, so it does not become geometry.

Streaming and memory-bounded: each frame is reduced to its own unique voxels at once (which is also
what makes the view count a count of distinct frames), and those per-frame tables are merged into the
running table every `merge_every_frames` frames by one sort — memory is the number of occupied
voxels plus a few frames, not the number of points.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from cgisnet.geometry import (
    Intrinsics,
    backproject_depth,
    grid_subsample,
    project_points,
    transform_points,
)
from cgisnet.io.errors import InputError

log = logging.getLogger(__name__)

# Voxel coordinates are packed into one int64: 21 bits per axis, offset so that they are positive.
_KEY_BITS = 21
_KEY_OFFSET = 1 << (_KEY_BITS - 1)


@dataclass(frozen=True)
class FusionConfig:
    """How frames are fused into a reconstruction."""

    voxel_m: float = 0.02
    """Voxel edge length of the fused (high-resolution, `_vh_clean.ply`) cloud, metres."""
    coarse_voxel_m: float = 0.05
    """Grid of the low-resolution cloud (`_vh_clean_2.ply`), metres; subsampled from the fused one."""
    min_views: int = 2
    """A voxel is kept only if at least this many distinct frames observed it."""
    min_depth_m: float = 0.1
    """Depth at or below this is ignored, metres."""
    max_depth_m: float = 4.0
    """Depth beyond this is ignored (far depth is noisy), metres."""
    pixel_stride: int = 1
    """Use every n-th depth pixel along each image axis (1 = all)."""
    merge_every_frames: int = 16
    """Per-frame voxel tables are merged into the running table after this many frames."""

    def __post_init__(self) -> None:
        if not (self.voxel_m > 0 and self.coarse_voxel_m > 0):
            raise ValueError("voxel_m and coarse_voxel_m must be positive")
        if self.min_views < 1 or self.pixel_stride < 1 or self.merge_every_frames < 1:
            raise ValueError("min_views, pixel_stride and merge_every_frames must be >= 1")
        if not self.max_depth_m > self.min_depth_m >= 0:
            raise ValueError("need 0 <= min_depth_m < max_depth_m")


@dataclass
class FusedCloud:
    """The fused reconstruction: one point per kept voxel."""

    xyz: np.ndarray
    """(N, 3) float32 world coordinates (mean of the voxel's points), metres."""
    rgb: np.ndarray
    """(N, 3) uint8 mean colour."""
    views: np.ndarray
    """(N,) int32 number of distinct frames that observed the voxel."""

    def __len__(self) -> int:
        return len(self.xyz)

    def subsampled(self, grid_m: float) -> FusedCloud:
        """The cloud on a coarser grid (barycentres, mean colours, max views per cell)."""
        if len(self) == 0:
            return self
        pts, feats, _ = grid_subsample(
            self.xyz, grid_m, features=np.column_stack([self.rgb, self.views]).astype(np.float64)
        )
        rgb = np.clip(np.rint(feats[:, :3]), 0, 255).astype(np.uint8)
        return FusedCloud(pts, rgb, np.rint(feats[:, 3]).astype(np.int32))


def pack_voxel_keys(points: np.ndarray, voxel_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(codes (M,) int64, kept mask (N,)) — one int64 per point's voxel; points beyond the packable
    range (±2^20 voxels, ±20 km at 2 cm) are dropped."""
    keys = np.floor(points / voxel_m)
    inside = np.all(np.abs(keys) < _KEY_OFFSET, axis=1)
    k = keys[inside].astype(np.int64) + _KEY_OFFSET
    codes = (k[:, 0] << (2 * _KEY_BITS)) | (k[:, 1] << _KEY_BITS) | k[:, 2]
    return codes, inside


def _reduce_sorted(codes: np.ndarray, *columns: np.ndarray) -> tuple[np.ndarray, ...]:
    """Group rows by code: (unique codes, per-column sums), exact for integer columns."""
    order = np.argsort(codes, kind="stable")
    sorted_codes = codes[order]
    starts = np.flatnonzero(np.r_[True, sorted_codes[1:] != sorted_codes[:-1]])
    sums = tuple(np.add.reduceat(col[order], starts, axis=0) for col in columns)
    return (sorted_codes[starts], *sums)


def _rigid_transform(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    """`transform_points`, written as three axpy rows: an (N, 3) @ (3, 3) matmul is several times
    slower than this for large N (the inner dimension is too small for BLAS)."""
    out = np.empty_like(points)
    for row in range(3):
        r = pose[row]
        out[:, row] = points[:, 0] * r[0] + points[:, 1] * r[1] + points[:, 2] * r[2] + r[3]
    return out


class VoxelFusion:
    """Accumulates frames (`add_frame`) and returns the fused cloud (`result`)."""

    def __init__(
        self,
        config: FusionConfig,
        depth_intrinsics: Intrinsics,
        color_intrinsics: Intrinsics | None = None,
        depth_to_color: np.ndarray | None = None,
    ) -> None:
        self.config = config
        self.depth_intrinsics = depth_intrinsics
        self.color_intrinsics = color_intrinsics or depth_intrinsics
        self.depth_to_color = np.eye(4) if depth_to_color is None else np.asarray(depth_to_color)
        # Colour can be read at the depth pixel itself only when the two cameras coincide.
        c, d = self.color_intrinsics, depth_intrinsics
        self._same_camera = (
            (c.width, c.height) == (d.width, d.height)
            and np.allclose(c.matrix, d.matrix)
            and np.allclose(self.depth_to_color, np.eye(4))
        )
        self.frames_added = 0
        self.points_added = 0
        self.points_dropped_out_of_range = 0
        self._codes = np.zeros(0, np.int64)
        self._views = np.zeros(0, np.int64)
        self._counts = np.zeros(0, np.int64)
        self._sum_xyz = np.zeros((0, 3), np.float64)
        self._sum_rgb = np.zeros((0, 3), np.int64)
        self._pending: list[tuple[np.ndarray, ...]] = []

    def _colours(self, points_cam: np.ndarray, pixel: np.ndarray, color: np.ndarray):
        """Colour of each depth point, and a mask of the points that have one."""
        flat = color.reshape(-1, 3)
        if self._same_camera:
            return flat[pixel], np.ones(len(pixel), bool)
        c = self.color_intrinsics
        u, v, _ = project_points(transform_points(self.depth_to_color, points_cam), c)
        with np.errstate(invalid="ignore"):
            ui, vi = np.rint(u), np.rint(v)
            ok = (ui >= 0) & (ui < c.width) & (vi >= 0) & (vi < c.height)
        idx = vi[ok].astype(np.int64) * c.width + ui[ok].astype(np.int64)
        return flat[idx], ok

    def add_frame(self, depth_m: np.ndarray, color: np.ndarray, pose: np.ndarray) -> int:
        """Fuse one frame (depth in metres, colour uint8 RGB, camera-to-world pose); returns the
        number of points it contributed."""
        cfg = self.config
        if color.shape[:2] != (self.color_intrinsics.height, self.color_intrinsics.width):
            raise InputError(f"colour shape {color.shape} does not match the colour intrinsics")
        pts_cam, pixel = backproject_depth(
            depth_m, self.depth_intrinsics, cfg.pixel_stride, cfg.min_depth_m, cfg.max_depth_m
        )
        rgb, has_colour = self._colours(pts_cam, pixel, color)
        world = _rigid_transform(pose, pts_cam[has_colour])
        codes, inside = pack_voxel_keys(world, cfg.voxel_m)
        self.points_dropped_out_of_range += int(len(world) - len(codes))
        self.frames_added += 1
        if len(codes) == 0:
            return 0
        self.points_added += len(codes)
        ones = np.ones(len(codes), np.int64)
        codes, counts, sum_xyz, sum_rgb = _reduce_sorted(
            codes, ones, world[inside], rgb[inside].astype(np.int64)
        )
        # One view per voxel per frame: the frame's table is already unique.
        self._pending.append((codes, np.ones(len(codes), np.int64), counts, sum_xyz, sum_rgb))
        if len(self._pending) >= cfg.merge_every_frames:
            self._merge()
        return len(codes)

    def _merge(self) -> None:
        if not self._pending:
            return
        parts = [(self._codes, self._views, self._counts, self._sum_xyz, self._sum_rgb)]
        parts += self._pending
        self._pending = []
        columns = [np.concatenate([p[i] for p in parts]) for i in range(5)]
        self._codes, self._views, self._counts, self._sum_xyz, self._sum_rgb = _reduce_sorted(
            *columns
        )

    @property
    def num_voxels(self) -> int:
        """Occupied voxels so far (seen by any number of frames)."""
        self._merge()
        return len(self._codes)

    def result(self) -> FusedCloud:
        """Voxels seen by at least `min_views` frames, ordered by voxel key (deterministic)."""
        self._merge()
        keep = self._views >= self.config.min_views
        n = self._counts[keep][:, None]
        xyz = (self._sum_xyz[keep] / n).astype(np.float32)
        rgb = np.clip(np.rint(self._sum_rgb[keep] / n), 0, 255).astype(np.uint8)
        return FusedCloud(xyz, rgb, self._views[keep].astype(np.int32))
