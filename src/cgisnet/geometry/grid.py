"""Grid subsampling (KPConv's recipe): one point per occupied voxel.

Voxel origin = floor(min / dl) · dl; each voxel keeps the barycentre of its points, the mean of their
features and the most frequent label (ties go to the smallest label value).
"""

from __future__ import annotations

import numpy as np


def voxel_keys(points: np.ndarray, dl: float) -> np.ndarray:
    """Integer voxel coordinates (N, 3) of each point for a grid of cell size `dl`."""
    points = np.asarray(points, dtype=np.float64)
    origin = np.floor(points.min(axis=0) / dl) * dl
    return np.floor((points - origin) / dl).astype(np.int64)


def grid_subsample(
    points: np.ndarray,
    dl: float,
    features: np.ndarray | None = None,
    labels: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Subsample `points` (N, 3) on a grid of cell size `dl` metres.

    Returns `(points (M, 3) float32, features (M, F) float32 or None, labels (M,) or None)`, voxels
    in lexicographic order of their integer coordinates (deterministic).
    """
    if dl <= 0:
        raise ValueError(f"grid size must be positive, got {dl}")
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {points.shape}")
    if len(points) == 0:
        empty_f = None if features is None else np.zeros((0, np.shape(features)[1]), np.float32)
        empty_l = None if labels is None else np.zeros((0,), np.asarray(labels).dtype)
        return np.zeros((0, 3), np.float32), empty_f, empty_l
    inverse, m = voxel_index(points, dl)
    counts = np.bincount(inverse, minlength=m)[:, None]
    # bincount adds in input order (like np.add.at), so sums are deterministic.
    out_points = np.stack([np.bincount(inverse, points[:, k], m) for k in range(3)], axis=1)
    out_points /= counts
    out_features = None
    if features is not None:
        features = np.asarray(features, dtype=np.float64)
        sums = [np.bincount(inverse, features[:, k], m) for k in range(features.shape[1])]
        out_features = (np.stack(sums, axis=1).reshape(m, -1) / counts).astype(np.float32)
    out_labels = None
    if labels is not None:
        out_labels = majority_per_group(inverse, np.asarray(labels), m)
    return out_points.astype(np.float32), out_features, out_labels


def voxel_index(points: np.ndarray, dl: float) -> tuple[np.ndarray, int]:
    """Voxel id of every point (ids in lexicographic order of the voxel coordinates) and the count.

    Keys are packed into one int64 and sorted once (about 4x faster than `np.unique(axis=0)`).
    """
    keys = voxel_keys(points, dl)
    dims = keys.max(axis=0) + 1
    packed = (keys[:, 0] * dims[1] + keys[:, 1]) * dims[2] + keys[:, 2]
    order = np.argsort(packed)
    sorted_keys = packed[order]
    new_cell = np.r_[False, sorted_keys[1:] != sorted_keys[:-1]]
    inverse = np.empty(len(packed), np.int64)
    inverse[order] = np.cumsum(new_cell)
    return inverse, int(inverse[order[-1]]) + 1


def majority_per_group(group: np.ndarray, labels: np.ndarray, num_groups: int) -> np.ndarray:
    """Most frequent label per group (ties: smallest label), vectorised."""
    values, label_index = np.unique(labels, return_inverse=True)
    label_index = label_index.reshape(-1)
    pair = group.astype(np.int64) * len(values) + label_index
    pair_ids, pair_counts = np.unique(pair, return_counts=True)
    pair_group = pair_ids // len(values)
    pair_label = pair_ids % len(values)
    # Sort by group, then count descending, then label ascending; the first row per group wins.
    order = np.lexsort((pair_label, -pair_counts, pair_group))
    first = np.ones(len(order), bool)
    first[1:] = pair_group[order][1:] != pair_group[order][:-1]
    winners = order[first]
    out = np.zeros(num_groups, dtype=labels.dtype)
    out[pair_group[winners]] = values[pair_label[winners]]
    return out
