"""Rigid transforms as 4 × 4 matrices (camera-to-world, as ScanNet stores poses)."""

from __future__ import annotations

import numpy as np


def is_valid_pose(pose: np.ndarray) -> bool:
    """True if `pose` is a finite 4 × 4 rigid transform (ScanNet marks lost tracking with -inf)."""
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        return False
    r = pose[:3, :3]
    if not np.allclose(pose[3], [0.0, 0.0, 0.0, 1.0], atol=1e-4):
        return False
    return bool(np.allclose(r @ r.T, np.eye(3), atol=1e-3) and np.linalg.det(r) > 0)


def invert_pose(pose: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4 × 4 transform (uses the transpose of the rotation)."""
    pose = np.asarray(pose, dtype=np.float64)
    inv = np.eye(4)
    r = pose[:3, :3]
    inv[:3, :3] = r.T
    inv[:3, 3] = -r.T @ pose[:3, 3]
    return inv


def transform_points(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4 × 4 transform to (N, 3) points, float64.

    Written one output axis at a time rather than as a BLAS matmul, so the result does not depend on
    the thread count or the batch it is computed in (builds are byte-reproducible).
    """
    t = np.asarray(pose, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    out = np.empty((len(p), 3), np.float64)
    for k in range(3):
        out[:, k] = p[:, 0] * t[k, 0] + p[:, 1] * t[k, 1] + p[:, 2] * t[k, 2] + t[k, 3]
    return out
