"""Training place tuples (docs/paper.md E.4): positives and negatives per keyframe, within each scan.

Using world centroids: j is a positive of k iff same scan, j != k and distance < `positive_m`;
a negative iff same scan and distance > `negative_m` (strict; between the two is neither).
Lists hold keyframe indices within the scan (as the official `vlad_pos_neg`), ascending. The scene
of every scan is stored so a loader can draw cross-scene negatives (never from the same scene).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class ScanKeyframes:
    """The keyframes of one scan, in keyframe order, as the split-level steps need them."""

    scan: str
    scene: str
    frames: list[int]
    centroids_world: np.ndarray
    """(n, 3) float64."""


def pairwise_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Euclidean distances (len(a), len(b)) between two sets of 3-D points."""
    a = np.asarray(a, np.float64).reshape(-1, 3)
    b = np.asarray(b, np.float64).reshape(-1, 3)
    return np.sqrt(np.sum((a[:, None, :] - b[None, :, :]) ** 2, axis=-1))


def positives_negatives(
    centroids_world: np.ndarray, positive_m: float, negative_m: float
) -> tuple[list[list[int]], list[list[int]]]:
    """Per keyframe: (positive indices, negative indices) among the same scan's keyframes."""
    d = pairwise_distances(centroids_world, centroids_world)
    n = len(d)
    pos = (d < positive_m) & ~np.eye(n, dtype=bool)
    neg = d > negative_m
    return [np.flatnonzero(r).tolist() for r in pos], [np.flatnonzero(r).tolist() for r in neg]


def tuples_document(split: str, scans: list[ScanKeyframes], positive_m: float, negative_m: float):
    """The `tuples/<split>.json` artifact."""
    out = {}
    for s in scans:
        pos, neg = positives_negatives(s.centroids_world, positive_m, negative_m)
        out[s.scan] = {"scene": s.scene, "frames": s.frames, "positives": pos, "negatives": neg}
    return {
        "format": "cgisnet.build.tuples/1",
        "split": split,
        "positive_m": positive_m,
        "negative_m": negative_m,
        "scan_order": [s.scan for s in scans],
        "scans": out,
    }
