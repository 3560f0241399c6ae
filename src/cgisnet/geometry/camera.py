"""Pinhole camera: intrinsics, depth back-projection and point projection.

Camera frame convention (ScanNet, OpenCV): x right, y down, z forward, metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Intrinsics:
    """A pinhole camera with its image size."""

    fx: float
    """Focal length along x, pixels."""
    fy: float
    """Focal length along y, pixels."""
    cx: float
    """Principal point x, pixels."""
    cy: float
    """Principal point y, pixels."""
    width: int
    """Image width, pixels."""
    height: int
    """Image height, pixels."""

    @property
    def matrix(self) -> np.ndarray:
        """The 3 × 3 matrix K."""
        return np.array(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64
        )

    @property
    def matrix4(self) -> np.ndarray:
        """The 4 × 4 matrix ScanNet writes to `intrinsic_*.txt`."""
        m = np.eye(4)
        m[:3, :3] = self.matrix
        return m

    @classmethod
    def from_matrix(cls, k: np.ndarray, width: int, height: int) -> Intrinsics:
        """From a 3 × 3 or 4 × 4 intrinsic matrix."""
        k = np.asarray(k, dtype=np.float64)
        if k.shape not in ((3, 3), (4, 4)):
            raise ValueError(f"intrinsic matrix must be 3x3 or 4x4, got shape {k.shape}")
        if not np.all(np.isfinite(k[:3, :3])) or k[0, 0] <= 0 or k[1, 1] <= 0:
            raise ValueError(f"intrinsic matrix has non-finite or non-positive focal lengths: {k}")
        return cls(float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]), width, height)

    def scaled(self, width: int, height: int) -> Intrinsics:
        """The same camera at another image resolution."""
        sx, sy = width / self.width, height / self.height
        return Intrinsics(
            self.fx * sx,
            self.fy * sy,
            (self.cx + 0.5) * sx - 0.5,
            (self.cy + 0.5) * sy - 0.5,
            width,
            height,
        )


def backproject_depth(
    depth_m: np.ndarray,
    intrinsics: Intrinsics,
    stride: int = 1,
    min_depth_m: float = 0.0,
    max_depth_m: float = np.inf,
) -> tuple[np.ndarray, np.ndarray]:
    """Back-project a depth map (metres, 0 = missing) to camera-frame points.

    Returns `(points (N, 3) float64, pixel_index (N,) int64)`, where `pixel_index` is the row-major
    index of each point's pixel in the full-resolution image (so colours can be gathered from it).
    Pixels with depth <= `min_depth_m`, > `max_depth_m` or non-finite are dropped.
    """
    depth_m = np.asarray(depth_m)
    if depth_m.shape != (intrinsics.height, intrinsics.width):
        raise ValueError(
            f"depth map shape {depth_m.shape} does not match intrinsics "
            f"{intrinsics.height}x{intrinsics.width}"
        )
    v, u = np.mgrid[0 : intrinsics.height : stride, 0 : intrinsics.width : stride]
    z = depth_m[v, u].astype(np.float64)
    keep = np.isfinite(z) & (z > min_depth_m) & (z <= max_depth_m)
    u, v, z = u[keep], v[keep], z[keep]
    x = (u - intrinsics.cx) * z / intrinsics.fx
    y = (v - intrinsics.cy) * z / intrinsics.fy
    return np.stack([x, y, z], axis=1), (v * intrinsics.width + u).astype(np.int64)


def project_points(
    points_cam: np.ndarray, intrinsics: Intrinsics
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Project camera-frame points to pixels.

    Returns `(u (N,) float, v (N,) float, z (N,) float)`; points with z <= 0 get u = v = nan.
    """
    p = np.asarray(points_cam, dtype=np.float64)
    z = p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.where(z > 0, intrinsics.fx * p[:, 0] / z + intrinsics.cx, np.nan)
        v = np.where(z > 0, intrinsics.fy * p[:, 1] / z + intrinsics.cy, np.nan)
    return u, v, z
