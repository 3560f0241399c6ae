"""Geometry routines against plain-loop references."""

from __future__ import annotations

from collections import Counter, defaultdict

import numpy as np
import pytest

from cgisnet.geometry import (
    Intrinsics,
    backproject_depth,
    grid_subsample,
    invert_pose,
    is_valid_pose,
    project_points,
    transform_points,
)


def random_pose(rng: np.random.Generator) -> np.ndarray:
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    pose = np.eye(4)
    pose[:3, :3] = q
    pose[:3, 3] = rng.normal(size=3)
    return pose


def test_grid_subsample_matches_dict_loop():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, size=(500, 3))
    feats = rng.uniform(0, 1, size=(500, 2))
    labels = rng.integers(0, 4, size=500)
    dl = 0.3
    out_p, out_f, out_l = grid_subsample(pts, dl, feats, labels)

    origin = np.floor(pts.min(axis=0) / dl) * dl
    groups: dict[tuple, list[int]] = defaultdict(list)
    for i, p in enumerate(pts):
        groups[tuple(int(np.floor(c)) for c in (p - origin) / dl)].append(i)
    assert len(out_p) == len(groups)
    for j, key in enumerate(sorted(groups)):
        idx = groups[key]
        np.testing.assert_allclose(out_p[j], pts[idx].mean(axis=0), atol=1e-6)
        np.testing.assert_allclose(out_f[j], feats[idx].mean(axis=0), atol=1e-6)
        counts = Counter(labels[idx].tolist())
        best = max(counts.values())
        assert out_l[j] == min(k for k, c in counts.items() if c == best)


def test_grid_subsample_empty_and_bad_input():
    p, f, lab = grid_subsample(np.zeros((0, 3)), 0.04, np.zeros((0, 3)), np.zeros(0, np.int32))
    assert p.shape == (0, 3) and f.shape == (0, 3) and lab.shape == (0,)
    with pytest.raises(ValueError, match="grid size"):
        grid_subsample(np.zeros((3, 3)), 0.0)
    with pytest.raises(ValueError, match="shape"):
        grid_subsample(np.zeros((3, 2)), 0.1)


def test_backproject_then_project_round_trip():
    intr = Intrinsics(100.0, 110.0, 15.5, 11.0, 32, 24)
    rng = np.random.default_rng(1)
    depth = rng.uniform(0.5, 3.0, size=(24, 32))
    depth[0, 0] = 0.0
    depth[1, 1] = np.nan
    pts, pix = backproject_depth(depth, intr)
    assert len(pts) == 32 * 24 - 2
    u, v, z = project_points(pts, intr)
    np.testing.assert_allclose(u, pix % 32, atol=1e-9)
    np.testing.assert_allclose(v, pix // 32, atol=1e-9)
    np.testing.assert_allclose(z, depth.reshape(-1)[pix])
    # plain loop for one pixel
    x = (5 - intr.cx) * depth[7, 5] / intr.fx
    i = np.flatnonzero(pix == 7 * 32 + 5)[0]
    assert pts[i, 0] == pytest.approx(x)
    with pytest.raises(ValueError, match="does not match"):
        backproject_depth(depth[:10], intr)


def test_project_behind_camera_is_nan():
    intr = Intrinsics(100.0, 100.0, 10.0, 10.0, 20, 20)
    u, v, _ = project_points(np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 1.0]]), intr)
    assert np.isnan(u[0]) and np.isnan(v[0]) and u[1] == 10.0


def test_intrinsics_matrix_and_scaling():
    intr = Intrinsics.from_matrix(np.array([[500, 0, 319.5], [0, 500, 239.5], [0, 0, 1]]), 640, 480)
    half = intr.scaled(320, 240)
    assert half.fx == 250 and half.cx == pytest.approx(159.5)
    assert intr.matrix4.shape == (4, 4)
    with pytest.raises(ValueError):
        Intrinsics.from_matrix(np.zeros((3, 3)), 10, 10)


def test_pose_inverse_transform_and_validity():
    rng = np.random.default_rng(2)
    pose = random_pose(rng)
    pts = rng.normal(size=(10, 3))
    back = transform_points(invert_pose(pose), transform_points(pose, pts))
    np.testing.assert_allclose(back, pts, atol=1e-12)
    assert is_valid_pose(pose)
    bad = pose.copy()
    bad[0, 0] = -np.inf
    assert not is_valid_pose(bad)
    assert not is_valid_pose(np.full((4, 4), -np.inf))
    assert not is_valid_pose(np.eye(3))
    scaled = pose.copy()
    scaled[:3, :3] *= 2
    assert not is_valid_pose(scaled)
