"""`register`: the query's prepared cloud onto a database entry's — correspondences, a robust
estimate, point-to-plane ICP, and the score re-ranking sorts by; or no pose, with the reason."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from cgisnet.io.errors import InputError
from cgisnet.registration.cloud import RegCloud
from cgisnet.registration.config import RegistrationConfig
from cgisnet.registration.estimate import apply, mutual_matches, ransac, spectral
from cgisnet.registration.icp import point_to_plane_icp


@dataclass(frozen=True)
class Registration:
    """The outcome of one registration."""

    transform: np.ndarray | None
    """(4, 4) float64 query cloud frame → database cloud frame; None = no pose."""
    score: float
    """What re-ranking sorts by (higher = better): the correspondences consistent with the
    robust estimate (times the colour agreement with `colour_sigma`); 0 when there is no pose."""
    overlap: float
    """Fraction of the query's keypoints within `overlap_m` of the database's after ICP."""
    inliers: int
    """Correspondences consistent with the robust estimate."""
    correspondences: int
    """Mutual nearest neighbours in feature space."""
    reason: str | None = None
    """Why there is no pose (None when there is one)."""

    @property
    def ok(self) -> bool:
        return self.transform is not None


def no_pose(reason: str, inliers: int = 0, correspondences: int = 0) -> Registration:
    return Registration(None, 0.0, 0.0, inliers, correspondences, reason)


def even_subset(n: int, at_most: int) -> np.ndarray:
    """`at_most` indices spread evenly over range(n) (all of them when n <= at_most)."""
    if n <= at_most:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, at_most).round().astype(np.int64))


def _features(
    cloud: RegCloud, kind: str, role: str, at_most: int, colour_weight: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    xyz, feats = _all_features(cloud, kind, role)
    if kind == "fpfh" and colour_weight > 0:
        feats = np.concatenate([feats, colour_weight * cloud.rgb], axis=1)
    keep = even_subset(len(xyz), at_most)
    return xyz[keep], feats[keep]


def _all_features(cloud: RegCloud, kind: str, role: str) -> tuple[np.ndarray, np.ndarray]:
    if kind == "fpfh":
        return cloud.xyz, cloud.fpfh
    if cloud.net_features is None or cloud.net_xyz is None:
        raise InputError(
            f"the {role} cloud has no network features: features='network' needs a method whose "
            "network gives every point a feature (CGiS-Net)"
        )
    return cloud.net_xyz, cloud.net_features


def register(
    query: RegCloud,
    target: RegCloud,
    cfg: RegistrationConfig,
    target_tree: cKDTree | None = None,
) -> Registration:
    """Register `query` onto `target` (both prepared with `cfg`); `target_tree` is a k-d tree of
    the target's keypoints, if one is at hand."""
    for role, cloud in (("query", query), ("database", target)):
        if len(cloud) < cfg.min_points:
            return no_pose(
                f"too few points: the {role} cloud has {len(cloud)} keypoints "
                f"at {cfg.voxel_m:g} m (at least {cfg.min_points} needed)"
            )
    q_xyz, q_feat = _features(query, cfg.features, "query", cfg.match_points, cfg.colour_weight)
    t_xyz, t_feat = _features(target, cfg.features, "database", cfg.match_points, cfg.colour_weight)
    pairs = mutual_matches(
        q_feat, t_feat, cfg.max_correspondences, cfg.features == "network", cfg.mutual
    )
    if len(pairs) < 3:
        return no_pose(f"no correspondences ({len(pairs)} mutual matches)", 0, len(pairs))
    src, dst = q_xyz[pairs[:, 0]], t_xyz[pairs[:, 1]]
    if cfg.estimator == "ransac":
        rng = np.random.default_rng(cfg.seed)
        est = ransac(src, dst, cfg.inlier_m, cfg.ransac_iterations, rng)
    else:
        est = spectral(src, dst, cfg.inlier_m)
    assert est is not None
    if est.inliers < cfg.min_inliers:
        return no_pose(
            f"no consistent overlap ({est.inliers} of {len(pairs)} correspondences agree, "
            f"{cfg.min_inliers} needed)",
            est.inliers,
            len(pairs),
        )
    tree = cKDTree(target.xyz) if target_tree is None else target_tree
    some = even_subset(len(query), cfg.icp_points)
    transform = point_to_plane_icp(
        query.xyz[some],
        target.xyz,
        target.normals,
        est.transform,
        cfg.icp_max_m,
        cfg.icp_iterations,
        tree,
        src_normals=query.normals[some],
    )
    if cfg.icp_iterations:  # a last few steps with every keypoint, at the overlap distance
        transform = point_to_plane_icp(
            query.xyz,
            target.xyz,
            target.normals,
            transform,
            cfg.overlap_m,
            cfg.icp_final_iterations,
            tree,
            src_normals=query.normals,
        )
    dist, j = tree.query(apply(transform, query.xyz), k=1, distance_upper_bound=cfg.overlap_m)
    near = np.isfinite(dist)
    overlap = float(near.mean())
    if overlap < cfg.min_overlap:
        return no_pose(
            f"no overlap: {100 * overlap:.1f} % of the query lies within {cfg.overlap_m:g} m of "
            f"the database cloud after registration ({100 * cfg.min_overlap:g} % needed)",
            est.inliers,
            len(pairs),
        )
    score = float(est.inliers)
    if cfg.colour_sigma > 0:
        diff = query.rgb[near] - target.rgb[j[near]]
        score *= float(np.exp(-np.mean(np.sum(diff**2, axis=1)) / (2 * cfg.colour_sigma**2)))
    return Registration(transform, score, overlap, est.inliers, len(pairs))
