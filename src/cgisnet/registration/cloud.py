"""`RegCloud`: a cloud prepared for registration once (what a database stores per entry).

Keypoints are the cloud on a `voxel_m` grid (barycentres, mean colours), with PCA normals turned
towards the camera and FPFH features; a network may add its own per-point features on its own
keypoints (`with_network`), averaged onto the same grid.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial import cKDTree

from cgisnet.geometry.grid import grid_subsample
from cgisnet.registration.config import RegistrationConfig
from cgisnet.registration.fpfh import estimate_normals, fpfh
from cgisnet.registration.threads import one_blas_thread


@dataclass(frozen=True)
class RegCloud:
    """Keypoints of one cloud, in the cloud's own (zero-meaned camera) frame."""

    xyz: np.ndarray
    """(M, 3) float64 keypoints, metres."""
    normals: np.ndarray
    """(M, 3) float64 unit normals, towards the camera."""
    rgb: np.ndarray
    """(M, 3) float32 mean colours in [0, 1]."""
    fpfh: np.ndarray
    """(M, 33) float32 FPFH features."""
    net_xyz: np.ndarray | None = None
    """(M', 3) float64 keypoints of the network features (None: none)."""
    net_features: np.ndarray | None = None
    """(M', F) float32 unit-norm per-point network features (None: none)."""
    centroid_camera: np.ndarray | None = None
    """(3,) float64 the camera-frame centroid the stored cloud was zero-meaned by (cloud →
    camera frame = + centroid_camera); None when unknown."""

    def __len__(self) -> int:
        return len(self.xyz)

    def tree(self) -> cKDTree:
        return cKDTree(self.xyz)

    def with_network(
        self, xyz: np.ndarray, features: np.ndarray, cfg: RegistrationConfig
    ) -> RegCloud:
        """This cloud with a network's per-point features (on its own points, any density)
        averaged onto the `cfg.voxel_m` grid and scaled to unit norm."""
        pts, feats = voxel_features(xyz, features, cfg.voxel_m)
        return replace(self, net_xyz=pts, net_features=feats)


def voxel_features(
    xyz: np.ndarray, features: np.ndarray, voxel_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """(points, unit-norm mean features) of `features` (N, F) on the `voxel_m` grid."""
    xyz = np.asarray(xyz, np.float64)
    if len(xyz) == 0:
        return np.zeros((0, 3)), np.zeros((0, np.shape(features)[1]), np.float32)
    pts, feats, _ = grid_subsample(xyz, voxel_m, np.asarray(features, np.float32))
    assert feats is not None
    norm = np.linalg.norm(feats, axis=1, keepdims=True)
    return pts.astype(np.float64), (feats / np.maximum(norm, 1e-12)).astype(np.float32)


def prepare_cloud(
    xyz: np.ndarray,
    rgb: np.ndarray | None,
    cfg: RegistrationConfig,
    centroid_camera: np.ndarray | None = None,
) -> RegCloud:
    """The keypoints of a stored cloud (N, 3) with colours (N, 3) in 0…255 (None: grey);
    `centroid_camera` is what it was zero-meaned by, so the camera sits at −centroid_camera
    (the normals turn towards it; None: towards the frame's origin)."""
    xyz = np.asarray(xyz, np.float64)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {xyz.shape}")
    colours = np.full((len(xyz), 3), 128.0) if rgb is None else np.asarray(rgb, np.float64)
    if len(xyz) == 0:
        empty = np.zeros((0, 3))
        return RegCloud(
            empty,
            empty,
            np.zeros((0, 3), np.float32),
            np.zeros((0, 33), np.float32),
            centroid_camera=centroid_camera,
        )
    pts, cols, _ = grid_subsample(xyz, cfg.voxel_m, colours / 255.0)
    assert cols is not None
    pts = pts.astype(np.float64)
    centre = None if centroid_camera is None else np.asarray(centroid_camera, np.float64)
    view = np.zeros(3) if centre is None else -centre
    tree = cKDTree(pts)
    normals = estimate_normals(pts, cfg.normal_radius_m, view, tree)
    features = fpfh(pts, normals, cfg.fpfh_radius_m, tree)
    return RegCloud(pts, normals, cols.astype(np.float32), features, centroid_camera=centre)


def prepare_clouds(
    clouds: Sequence,
    cfg: RegistrationConfig,
    point_features: Sequence[tuple[np.ndarray, np.ndarray]] | None = None,
) -> list[RegCloud]:
    """`prepare_cloud` of each stored `Cloud`, with a network's per-point features (one
    (points, features) pair per cloud) when given."""
    with one_blas_thread():
        out = [prepare_cloud(c.xyz, c.rgb, cfg, c.centroid_camera) for c in clouds]
    if point_features is not None:
        if len(point_features) != len(out):
            raise ValueError(f"{len(point_features)} feature sets for {len(out)} clouds")
        out = [r.with_network(p, f, cfg) for r, (p, f) in zip(out, point_features, strict=True)]
    return out
