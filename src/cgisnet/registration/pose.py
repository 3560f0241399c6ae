"""Rigid-transform bookkeeping of a query's pose: cloud ↔ world frames and pose errors.

A stored keyframe cloud is the camera-frame cloud minus its centroid (docs/data-format.md), so
cloud → world = pose · translate(centroid_camera). The query's camera pose in the world frame of
a database entry it was registered to = (entry's cloud → world) · registration · translate(−
query centroid_camera).
"""

from __future__ import annotations

import numpy as np


def translation(offset: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, 3] = np.asarray(offset, np.float64)
    return out


def cloud_to_world(pose: np.ndarray, centroid_camera: np.ndarray | None) -> np.ndarray:
    """(4, 4) stored cloud frame → world of a keyframe with camera-to-world `pose`."""
    offset = np.zeros(3) if centroid_camera is None else centroid_camera
    return np.asarray(pose, np.float64) @ translation(offset)


def query_camera_pose(
    database_pose: np.ndarray,
    database_centroid: np.ndarray | None,
    registration: np.ndarray,
    query_centroid: np.ndarray | None,
) -> np.ndarray:
    """(4, 4) camera-to-world pose of the query in the database entry's world frame."""
    offset = np.zeros(3) if query_centroid is None else np.asarray(query_centroid, np.float64)
    return cloud_to_world(database_pose, database_centroid) @ registration @ translation(-offset)


def rotation_deg(r: np.ndarray) -> float:
    """The angle of a rotation matrix, degrees."""
    c = (np.trace(np.asarray(r, np.float64)[:3, :3]) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def pose_error(estimate: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """(translation error m, rotation error degrees) of a camera-to-world pose estimate."""
    estimate, truth = np.asarray(estimate, np.float64), np.asarray(truth, np.float64)
    t = float(np.linalg.norm(estimate[:3, 3] - truth[:3, 3]))
    return t, rotation_deg(estimate[:3, :3].T @ truth[:3, :3])
