"""Point-to-plane ICP (Chen and Medioni 1992; the linearised small-angle step of Low 2004)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from cgisnet.registration.estimate import apply


def _step(src: np.ndarray, dst: np.ndarray, normals: np.ndarray) -> np.ndarray | None:
    """The (4, 4) increment minimising Σ ((R s + t − d) · n)² for small rotations."""
    a = np.concatenate([np.cross(src, normals), normals], axis=1)
    b = np.einsum("ij,ij->i", normals, dst - src)
    ata = a.T @ a
    if np.linalg.cond(ata) > 1e10:  # a plane or a line: the step is not determined
        return None
    x = np.linalg.solve(ata, a.T @ b)
    angle = float(np.linalg.norm(x[:3]))
    if angle > 0:  # the rotation vector as an exact rotation (Rodrigues)
        k = x[:3] / angle
        kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        r = np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx
    else:
        r = np.eye(3)
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = r, x[3:]
    return out


def point_to_plane_icp(
    src: np.ndarray,
    dst: np.ndarray,
    dst_normals: np.ndarray,
    transform: np.ndarray,
    max_distance: float,
    iterations: int,
    tree: cKDTree | None = None,
    tolerance: float = 1e-7,
    src_normals: np.ndarray | None = None,
    min_cos: float = 0.9,
) -> np.ndarray:
    """Refine `transform` (src frame → dst frame): each iteration pairs every moved source point
    with its nearest destination point within `max_distance` (with `src_normals`, only pairs
    whose normals agree to `min_cos`: a keypoint on an edge averages two surfaces and would pull
    the planes apart) and takes one point-to-plane step; stops when a step moves less than
    `tolerance` (metres / radians) or fewer than 6 pairs remain."""
    tree = cKDTree(dst) if tree is None else tree
    current = np.array(transform, np.float64)
    for _ in range(iterations):
        moved = apply(current, src)
        dist, j = tree.query(moved, k=1, distance_upper_bound=max_distance)
        keep = np.isfinite(dist)
        if src_normals is not None:
            jj = np.where(keep, j, 0)
            cos = np.abs(np.einsum("ij,ij->i", src_normals @ current[:3, :3].T, dst_normals[jj]))
            keep &= cos >= min_cos
        if keep.sum() < 6:
            break
        step = _step(moved[keep], dst[j[keep]], dst_normals[j[keep]])
        if step is None:
            break
        current = step @ current
        moved_by = np.linalg.norm(step[:3, 3]) + np.linalg.norm(step[:3, :3] - np.eye(3))
        if moved_by < tolerance:
            break
    return current
