"""Placing objects in a rectangular room without collisions.

Floor space is a 5 cm height map (the tallest object over each cell; door swing zones get a tiny
height so furniture avoids them but wall items do not); each wall keeps the rectangles
(along-wall interval × height interval) of what is mounted on or pushed against it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cgisnet.synth.furniture import Groups
from cgisnet.synth.primitives import Part, rotation_z

GRID_M = 0.05
OCCUPY_GROW_M = 0.02
DOOR_ZONE_HEIGHT = 1e-3


@dataclass
class PlacedObject:
    """An object instance in the room frame."""

    object_id: int
    """Instance id (0..5 are the shell: 4 walls, floor, ceiling)."""
    raw_category: str
    """Raw category (aggregation label)."""
    parts: list[Part]
    """Its boxes, object frame."""
    position: np.ndarray
    """(3,) object origin in the room frame."""
    yaw: float
    """Rotation about z, radians."""
    builder: str
    """Which builder made it."""
    mode: str
    """`floor` (stands on the floor), `wall` (mounted), `on` (stands on another object) or
    `ceiling`."""
    group: int
    """Object id of the first object its builder made (itself for that one); a group moves as one."""
    wall: int = -1
    """Wall it is against or mounted on (0: x=0, 1: x=Lx, 2: y=0, 3: y=Ly), -1 if none."""


def extents(parts: list[Part]) -> np.ndarray:
    """(6,) xmin, xmax, ymin, ymax, zmin, zmax of parts in their frame."""
    c = np.array([p.center for p in parts])
    h = np.array([p.half for p in parts])
    lo, hi = (c - h).min(0), (c + h).max(0)
    return np.array([lo[0], hi[0], lo[1], hi[1], lo[2], hi[2]])


def group_extents(groups: Groups) -> np.ndarray:
    return extents([p for _, parts in groups for p in parts])


def wall_frame(size: np.ndarray, wall: int) -> tuple[np.ndarray, np.ndarray, float, float]:
    """(origin p0 (2,), inward normal (2,), yaw, length) of a wall; points on it are p0 + a·t with
    t = (cos yaw, sin yaw) and objects at yaw face the room."""
    lx, ly = size[0], size[1]
    table = {
        0: ((0.0, ly), (1.0, 0.0), -np.pi / 2, ly),
        1: ((lx, 0.0), (-1.0, 0.0), np.pi / 2, ly),
        2: ((0.0, 0.0), (0.0, 1.0), 0.0, lx),
        3: ((lx, ly), (0.0, -1.0), np.pi, lx),
    }
    p0, n, yaw, length = table[wall]
    return np.array(p0), np.array(n), yaw, length


class Placer:
    """Collision bookkeeping for one room."""

    def __init__(self, size: np.ndarray):
        self.size = np.asarray(size, dtype=np.float64)
        self.height = np.zeros(
            (int(np.ceil(size[0] / GRID_M)), int(np.ceil(size[1] / GRID_M))), np.float32
        )
        self.wall_rects: dict[int, list[tuple[float, float, float, float]]] = {
            w: [] for w in range(4)
        }

    def cells(self, position: np.ndarray, yaw: float, ext: np.ndarray, grow_m: float = 0.0):
        """Grid cells whose centres lie in the footprint (grown by `grow_m`); None if it leaves
        the room."""
        x0, x1, y0, y1 = ext[0] - grow_m, ext[1] + grow_m, ext[2] - grow_m, ext[3] + grow_m
        corners = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
        r = rotation_z(np.float64(yaw))[:2, :2]
        world = corners @ r.T + position[:2]
        if grow_m == 0.0 and (np.any(world < -1e-6) or np.any(world > self.size[:2] + 1e-6)):
            return None
        lo = np.clip(np.floor(world.min(0) / GRID_M).astype(int), 0, self.height.shape)
        hi = np.clip(np.ceil(world.max(0) / GRID_M).astype(int), 0, self.height.shape)
        i, j = np.meshgrid(np.arange(lo[0], hi[0]), np.arange(lo[1], hi[1]), indexing="ij")
        centres = (np.stack([i.ravel(), j.ravel()], 1) + 0.5) * GRID_M
        local = (centres - position[:2]) @ r
        inside = (
            (local[:, 0] >= x0) & (local[:, 0] <= x1) & (local[:, 1] >= y0) & (local[:, 1] <= y1)
        )
        return i.ravel()[inside], j.ravel()[inside]

    def floor_free(self, position, yaw, ext, clearance_m: float = 0.02) -> bool:
        if self.cells(position, yaw, ext) is None:
            return False
        i, j = self.cells(position, yaw, ext, clearance_m)
        return not np.any(self.height[i, j] > 0)

    def occupy(self, position, yaw, ext, height: float | None = None) -> None:
        # Grown a little, so that thin parts and cells only partly covered count as occupied.
        i, j = self.cells(position, yaw, ext, OCCUPY_GROW_M)
        top = ext[5] if height is None else height
        self.height[i, j] = np.maximum(self.height[i, j], top)

    def wall_free(
        self, wall: int, a0: float, a1: float, z0: float, z1: float, margin_m: float = 0.05
    ) -> bool:
        length = wall_frame(self.size, wall)[3]
        if a0 < margin_m or a1 > length - margin_m or z1 > self.size[2]:
            return False
        return not any(
            a0 < b1 + margin_m and b0 < a1 + margin_m and z0 < w1 and w0 < z1
            for b0, b1, w0, w1 in self.wall_rects[wall]
        )

    def below(self, position, yaw, ext, z0: float) -> bool:
        """True if nothing on the floor under this footprint reaches above height `z0`."""
        if self.cells(position, yaw, ext, 0.0) is None:
            return False
        cells = self.cells(position, yaw, ext, OCCUPY_GROW_M)
        return not np.any(self.height[cells] > z0)


def against_wall(size, wall: int, along: float, ext: np.ndarray, gap_m: float = 0.02):
    """Object origin and yaw that put the back (ymin) of `ext` against a wall, its x centre at `along`."""
    p0, n, yaw, _ = wall_frame(size, wall)
    t = np.array([np.cos(yaw), np.sin(yaw)])
    xy = p0 + (along - 0.5 * (ext[0] + ext[1])) * t + (gap_m - ext[2]) * n
    return np.array([xy[0], xy[1], 0.0]), yaw


def relative_pose(anchor: PlacedObject, local_xy: np.ndarray, yaw_offset: float):
    """Origin and yaw of something placed at `local_xy` in an anchor's frame."""
    r = rotation_z(np.float64(anchor.yaw))[:2, :2]
    xy = anchor.position[:2] + r @ local_xy
    return np.array([xy[0], xy[1], 0.0]), float(anchor.yaw + yaw_offset)


def support_height(anchor: PlacedObject, local_xy: np.ndarray) -> float:
    """Top of the anchor's highest part above a point of its frame (0 if none)."""
    tops = [
        p.center[2] + p.half[2]
        for p in anchor.parts
        if np.all(np.abs(local_xy - p.center[:2]) <= p.half[:2])
    ]
    return float(max(tops, default=0.0))


def largest_top_part(anchor: PlacedObject) -> Part:
    return max(anchor.parts, key=lambda p: p.half[0] * p.half[1])
