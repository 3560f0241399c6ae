"""Procedural clouds for the registration tests: a room corner with furniture, stored as the
builder stores keyframes (camera frame, zero-meaned, 4 cm grid)."""

from __future__ import annotations

import numpy as np

from cgisnet.geometry.grid import grid_subsample
from cgisnet.io.cloud import Cloud


def _plane(origin, u, v, nu, nv, step, rng):
    a, b = np.meshgrid(np.arange(nu) * step, np.arange(nv) * step, indexing="ij")
    pts = origin + a.reshape(-1, 1) * u + b.reshape(-1, 1) * v
    return pts + rng.normal(0, 0.002, pts.shape)


def _box(corner, size, step, rng):
    x, y, z = size
    c = np.asarray(corner, float)
    e = np.eye(3)
    faces = [
        _plane(c, e[0], e[1], int(x / step), int(y / step), step, rng),
        _plane(c + np.array([0, 0, z]), e[0], e[1], int(x / step), int(y / step), step, rng),
        _plane(c, e[0], e[2], int(x / step), int(z / step), step, rng),
        _plane(c + np.array([0, y, 0]), e[0], e[2], int(x / step), int(z / step), step, rng),
        _plane(c, e[1], e[2], int(y / step), int(z / step), step, rng),
        _plane(c + np.array([x, 0, 0]), e[1], e[2], int(y / step), int(z / step), step, rng),
    ]
    return np.concatenate(faces)


def room_points(seed: int = 0, offset=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """(points, colours 0…255) of a furnished room corner, world frame (z up), metres."""
    rng = np.random.default_rng(seed)
    step = 0.02
    e = np.eye(3)
    parts = [
        _plane(np.zeros(3), e[0], e[1], 150, 150, step, rng),  # floor 3 × 3 m
        _plane(np.zeros(3), e[0], e[2], 150, 120, step, rng),  # wall
        _plane(np.zeros(3), e[1], e[2], 150, 120, step, rng),  # wall
        _box([0.5, 0.4, 0.0], [0.8, 0.5, 0.75], step, rng),  # desk
        _box([1.6, 1.2, 0.0], [0.4, 0.4, 0.45], step, rng),  # stool
        _box([0.2, 1.8, 0.0], [0.5, 0.9, 1.6], step, rng),  # shelf
        _box([1.2, 0.1, 0.75], [0.3, 0.2, 0.3], step, rng),  # box on the floor's edge
    ]
    pts = np.concatenate(parts) + np.asarray(offset)
    colours = np.clip(60 + 60 * np.sin(3 * pts) + 40, 0, 255)
    return pts, colours


def as_keyframe(pts: np.ndarray, colours: np.ndarray, camera_to_world: np.ndarray) -> Cloud:
    """The stored keyframe cloud of world points seen from a camera: camera frame, 4 cm grid,
    zero-meaned, with its centroid recorded."""
    inv = np.linalg.inv(camera_to_world)
    cam = pts @ inv[:3, :3].T + inv[:3, 3]
    grid, cols, _ = grid_subsample(cam, 0.04, colours.astype(np.float32))
    centroid = grid.astype(np.float64).mean(axis=0)
    return Cloud(
        xyz=(grid - centroid).astype(np.float32),
        rgb=np.round(cols).astype(np.uint8),
        label=np.zeros(len(grid), np.int32),
        centroid_camera=centroid,
    )


def look_at(eye, target) -> np.ndarray:
    """A camera-to-world pose (x right, y down, z forward) at `eye` looking at `target`, z up."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([x, y, z], axis=1)
    pose[:3, 3] = eye
    return pose
