"""Normals (PCA of a radius neighbourhood) and FPFH features (Rusu et al., ICRA 2009), in numpy.

The pair feature is PCL's / Open3D's (`computePairFeatures`: the Darboux frame at the point whose
normal is closer to the line between the two, the angles θ, α, φ), each histogrammed into 11 bins;
SPFH(p) sums the pairs of p's neighbourhood, FPFH(p) = SPFH(p) + mean over neighbours q of
SPFH(q) / |p − q|, each of the three 11-bin blocks scaled to sum to 100 (Open3D's convention).
"""

from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.spatial import cKDTree

BINS = 11
FPFH_DIM = 3 * BINS


def radius_pairs(tree: cKDTree, radius: float) -> np.ndarray:
    """(P, 2) int64 pairs i < j of points within `radius` of each other."""
    pairs = tree.query_pairs(radius, output_type="ndarray")
    return np.asarray(pairs, np.int64).reshape(-1, 2)


def estimate_normals(
    xyz: np.ndarray, radius: float, viewpoint: np.ndarray, tree: cKDTree | None = None
) -> np.ndarray:
    """(N, 3) unit normals: the least-variance axis of the points within `radius` (the point
    itself and at least its 5 nearest neighbours), turned towards `viewpoint`."""
    xyz = np.asarray(xyz, np.float64)
    n = len(xyz)
    if n < 3:
        return np.tile([0.0, 0.0, 1.0], (n, 1))
    tree = cKDTree(xyz) if tree is None else tree
    pairs = radius_pairs(tree, radius)
    rows = np.concatenate([pairs[:, 0], pairs[:, 1], np.arange(n)])
    cols = np.concatenate([pairs[:, 1], pairs[:, 0], np.arange(n)])
    count = np.bincount(rows, minlength=n).astype(np.float64)
    mean = np.stack([np.bincount(rows, xyz[cols, k], n) for k in range(3)], 1) / count[:, None]
    d = xyz[cols] - mean[rows]
    cov = np.zeros((n, 3, 3))
    for a in range(3):
        for b in range(a, 3):
            cov[:, a, b] = cov[:, b, a] = np.bincount(rows, d[:, a] * d[:, b], n)
    few = count < 6  # too few within the radius: the 6 nearest instead
    if few.any():
        k = min(6, n)
        _, idx = tree.query(xyz[few], k=k)
        nb = xyz[idx.reshape(-1, k)]
        dd = nb - nb.mean(axis=1, keepdims=True)
        cov[few] = np.einsum("nki,nkj->nij", dd, dd)
    _, vectors = np.linalg.eigh(cov)
    normals = vectors[:, :, 0]
    flip = np.einsum("ij,ij->i", normals, np.asarray(viewpoint, np.float64) - xyz) < 0
    normals[flip] *= -1.0
    return normals


def pair_features(
    p1: np.ndarray, n1: np.ndarray, p2: np.ndarray, n2: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """PCL's pair feature (θ in [-π, π], α in [-1, 1], φ in [-1, 1]) of point pairs, vectorised."""
    dp = p2 - p1
    dist = np.linalg.norm(dp, axis=1)
    dist = np.where(dist > 0, dist, 1.0)
    a1 = np.einsum("ij,ij->i", n1, dp) / dist
    a2 = np.einsum("ij,ij->i", n2, dp) / dist
    swap = np.arccos(np.clip(np.abs(a1), 0, 1)) > np.arccos(np.clip(np.abs(a2), 0, 1))
    src_n = np.where(swap[:, None], n2, n1)
    tgt_n = np.where(swap[:, None], n1, n2)
    dp = np.where(swap[:, None], -dp, dp)
    phi = np.where(swap, -a2, a1)
    v = np.cross(dp, src_n)
    vn = np.linalg.norm(v, axis=1)
    ok = vn > 1e-12
    v = np.where(ok[:, None], v / np.where(ok, vn, 1.0)[:, None], 0.0)
    w = np.cross(src_n, v)
    alpha = np.einsum("ij,ij->i", v, tgt_n)
    theta = np.arctan2(np.einsum("ij,ij->i", w, tgt_n), np.einsum("ij,ij->i", src_n, tgt_n))
    return np.where(ok, theta, 0.0), np.where(ok, alpha, 0.0), np.where(ok, phi, 0.0)


def _bins(values: np.ndarray, low: float, high: float) -> np.ndarray:
    return np.clip(np.floor(BINS * (values - low) / (high - low)), 0, BINS - 1).astype(np.int64)


def fpfh(
    xyz: np.ndarray, normals: np.ndarray, radius: float, tree: cKDTree | None = None
) -> np.ndarray:
    """(N, 33) float32 FPFH features of the points (a point without neighbours: zeros)."""
    xyz = np.asarray(xyz, np.float64)
    n = len(xyz)
    if n == 0:
        return np.zeros((0, FPFH_DIM), np.float32)
    tree = cKDTree(xyz) if tree is None else tree
    pairs = radius_pairs(tree, radius)
    i, j = pairs[:, 0], pairs[:, 1]
    theta, alpha, phi = pair_features(xyz[i], normals[i], xyz[j], normals[j])
    codes = [_bins(theta, -np.pi, np.pi), _bins(alpha, -1, 1) + BINS, _bins(phi, -1, 1) + 2 * BINS]
    ends = np.concatenate([i, j])
    flat = np.concatenate([ends * FPFH_DIM + np.concatenate([c, c]) for c in codes])
    spfh = np.bincount(flat, minlength=n * FPFH_DIM).astype(np.float64).reshape(n, FPFH_DIM)
    count = np.bincount(ends, minlength=n).astype(np.float64)
    spfh /= np.maximum(count, 1.0)[:, None]
    dist = np.linalg.norm(xyz[i] - xyz[j], axis=1)
    w = 1.0 / np.maximum(dist, 1e-6)
    weights = sparse.csr_matrix(
        (np.concatenate([w, w]), (np.concatenate([i, j]), np.concatenate([j, i]))), shape=(n, n)
    )
    out = spfh + (weights @ spfh) / np.maximum(count, 1.0)[:, None]
    for b in range(3):
        block = out[:, b * BINS : (b + 1) * BINS]
        total = block.sum(axis=1, keepdims=True)
        block *= 100.0 / np.where(total > 0, total, 1.0)
    return out.astype(np.float32)
