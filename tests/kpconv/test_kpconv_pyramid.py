"""The per-cloud pyramid: grid subsampling, neighbours, pools, upsamples vs plain loops."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cgisnet.kpconv.pyramid import (
    PyramidConfig,
    cloud_neighborhoods,
    cloud_pyramid,
    pack_index_matrices,
    radius_neighbors,
    random_rotation,
    subsample_level,
)


def plane_cloud(n: int = 600, seed: int = 0) -> np.ndarray:
    """Points on two perpendicular noisy planes, ~1 m wide."""
    rng = np.random.default_rng(seed)
    a = rng.uniform(0, 1, (n // 2, 3)) * [1, 1, 0.01]
    b = rng.uniform(0, 1, (n - n // 2, 3)) * [1, 0.01, 1]
    return np.concatenate([a, b]).astype(np.float32)


def loop_grid_barycentres(points: np.ndarray, dl: float) -> set[tuple[float, ...]]:
    """Dict-of-voxels reference: barycentre of every occupied voxel (origin floor(min/dl)·dl)."""
    pts = points.astype(np.float64)
    origin = [math.floor(v / dl) * dl for v in pts.min(axis=0)]
    cells: dict[tuple[int, ...], list[np.ndarray]] = {}
    for p in pts:
        key = tuple(math.floor((p[i] - origin[i]) / dl) for i in range(3))
        cells.setdefault(key, []).append(p)
    return {tuple(np.round(np.mean(v, axis=0), 5)) for v in cells.values()}


def loop_neighbors(queries, supports, radius, limit):
    """Brute force: all supports within radius, sorted by distance, first `limit` kept."""
    rows = []
    for q in queries.astype(np.float64):
        d = [float(np.linalg.norm(s - q)) for s in supports.astype(np.float64)]
        inside = sorted((dist, j) for j, dist in enumerate(d) if dist < radius)
        rows.append([j for _, j in inside][: limit if limit is not None else None])
    return rows


def assert_rows_match(got: np.ndarray, ref: list[list[int]], queries, supports) -> None:
    """Same neighbour counts and the same sorted distances (ties may come in any order)."""
    for row, expected, q in zip(got, ref, queries.astype(np.float64), strict=True):
        n = len(expected)
        assert np.all(row[n:] == len(supports))  # shadow index after the real neighbours
        assert np.all(row[:n] < len(supports))
        got_d = np.linalg.norm(supports[row[:n]].astype(np.float64) - q, axis=1)
        ref_d = np.linalg.norm(supports[np.array(expected, int)].astype(np.float64) - q, axis=1)
        np.testing.assert_allclose(got_d, ref_d.reshape(got_d.shape), atol=1e-9)


def test_radii_follow_spec_a2():
    cfg = PyramidConfig()
    assert cfg.levels_dl_m == pytest.approx((0.04, 0.08, 0.16, 0.32, 0.64))
    assert [cfg.neighbor_radius_m(lv) for lv in range(5)] == pytest.approx(
        [0.10, 0.20, 0.96, 1.92, 3.84]
    )
    assert [cfg.pool_radius_m(lv) for lv in range(4)] == pytest.approx([0.10, 0.20, 0.96, 1.92])
    assert [cfg.upsample_radius_m(lv) for lv in range(4)] == pytest.approx([0.2, 0.4, 1.92, 3.84])
    assert cfg.conv_radius_m(3) == pytest.approx(0.8)


def test_grid_levels_match_dict_loop():
    xyz = plane_cloud()
    cfg = PyramidConfig(num_levels=3, deformable_levels=(False,) * 3, deformable_pools=(False,) * 2)
    levels = cloud_pyramid(xyz, cfg)
    assert np.array_equal(levels[0], xyz)
    for lv in (1, 2):
        got = {tuple(np.round(p.astype(np.float64), 5)) for p in levels[lv]}
        assert got == loop_grid_barycentres(levels[lv - 1], cfg.levels_dl_m[lv])


def test_rotated_grid_is_a_loop_on_rotated_points_and_seeded():
    xyz = plane_cloud(seed=1)
    rot = random_rotation(np.random.default_rng(4))
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(rot) == pytest.approx(1.0)
    sub = subsample_level(xyz, 0.08, rot)
    ref = loop_grid_barycentres(xyz @ rot, 0.08)
    got = {tuple(np.round(p, 5)) for p in (sub.astype(np.float64) @ rot)}
    assert len(got) == len(ref)
    ref_arr, got_arr = np.array(sorted(ref)), np.array(sorted(got))
    np.testing.assert_allclose(got_arr, ref_arr, atol=2e-5)
    cfg = PyramidConfig(random_grid_rotation=True)
    a = cloud_pyramid(xyz, cfg, np.random.default_rng(7))
    b = cloud_pyramid(xyz, cfg, np.random.default_rng(7))
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    with pytest.raises(ValueError, match="rng"):
        cloud_pyramid(xyz, cfg)


@pytest.mark.parametrize("limit", [None, 7])
def test_neighbors_match_brute_force(limit):
    rng = np.random.default_rng(2)
    supports = rng.uniform(0, 1, (120, 3)).astype(np.float32)
    queries = rng.uniform(0, 1, (40, 3)).astype(np.float32)
    got = radius_neighbors(queries, supports, 0.25, limit)
    ref = loop_neighbors(queries, supports, 0.25, limit)
    width = max(len(r) for r in ref)
    assert got.shape == (40, width)
    assert_rows_match(got, ref, queries, supports)


def test_pools_and_upsamples_match_brute_force():
    xyz = plane_cloud(400, seed=3)
    cfg = PyramidConfig(
        num_levels=3,
        deformable_levels=(False, True, True),
        deformable_pools=(False, True),
        neighbor_limits=(30, 60, 60),
        upsample_columns=3,
    )
    levels = cloud_pyramid(xyz, cfg)
    neighbors, pools, upsamples = cloud_neighborhoods(levels, cfg)
    for lv in range(3):
        ref = loop_neighbors(levels[lv], levels[lv], cfg.neighbor_radius_m(lv), cfg.limit(lv))
        assert_rows_match(neighbors[lv], ref, levels[lv], levels[lv])
    assert neighbors[1].shape[1] == 60  # the limit binds on the wide level
    for lv in range(2):
        ref = loop_neighbors(levels[lv + 1], levels[lv], cfg.pool_radius_m(lv), cfg.limit(lv))
        assert_rows_match(pools[lv], ref, levels[lv + 1], levels[lv])
        ref = loop_neighbors(levels[lv], levels[lv + 1], cfg.upsample_radius_m(lv), 3)
        assert_rows_match(upsamples[lv], ref, levels[lv], levels[lv + 1])
        assert np.all(upsamples[lv][:, 0] < len(levels[lv + 1]))  # a coarse nearest always exists
    assert pools[2].shape == (0, 1) and upsamples[2].shape == (0, 1)


def test_pack_index_matrices_shifts_and_moves_shadows():
    a = np.array([[0, 1, 2], [1, 2, 2]])  # support 2 → shadow 2
    b = np.array([[2, 0], [3, 3], [1, 2]])  # support 3 → shadow 3
    packed = pack_index_matrices([a, b], np.array([2, 3]))
    expected = np.array([[0, 1, 5], [1, 5, 5], [4, 2, 5], [5, 5, 5], [3, 4, 5]])
    np.testing.assert_array_equal(packed, expected)


def test_config_validation():
    with pytest.raises(ValueError, match="deformable_levels"):
        PyramidConfig(num_levels=3)
    with pytest.raises(ValueError, match="neighbor_limits"):
        PyramidConfig(neighbor_limits=(1, 2))
