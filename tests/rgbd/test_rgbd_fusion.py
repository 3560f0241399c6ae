"""Voxel fusion against a slow dict-based reference, and its rejection of single-view points."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cgisnet.geometry import Intrinsics
from cgisnet.rgbd.fusion import FusionConfig, VoxelFusion


def random_pose(rng: np.random.Generator, scale_m: float = 0.1) -> np.ndarray:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = rng.uniform(-0.2, 0.2)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    pose = np.eye(4)
    pose[:3, :3] = np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k
    pose[:3, 3] = rng.normal(scale=scale_m, size=3)
    return pose


def reference_fusion(frames, depth_intr, color_intr, cfg):
    """Per-pixel loops and a dict: voxel -> (frames that saw it, point sum, colour sum, count)."""
    cells: dict[tuple[int, int, int], list] = {}
    same = color_intr is depth_intr
    for f, (depth, color, pose) in enumerate(frames):
        for v in range(0, depth.shape[0], cfg.pixel_stride):
            for u in range(0, depth.shape[1], cfg.pixel_stride):
                z = float(depth[v, u])
                if not (z > cfg.min_depth_m and z <= cfg.max_depth_m):
                    continue
                p = np.array(
                    [
                        (u - depth_intr.cx) * z / depth_intr.fx,
                        (v - depth_intr.cy) * z / depth_intr.fy,
                        z,
                    ]
                )
                if same:
                    rgb = color[v, u]
                else:
                    cu = round(color_intr.fx * p[0] / p[2] + color_intr.cx)
                    cv = round(color_intr.fy * p[1] / p[2] + color_intr.cy)
                    if not (0 <= cu < color_intr.width and 0 <= cv < color_intr.height):
                        continue
                    rgb = color[cv, cu]
                w = pose[:3, :3] @ p + pose[:3, 3]
                key = tuple(math.floor(c / cfg.voxel_m) for c in w)
                cell = cells.setdefault(key, [set(), np.zeros(3), np.zeros(3), 0])
                cell[0].add(f)
                cell[1] += w
                cell[2] += rgb
                cell[3] += 1
    out = {}
    for key, (seen, sxyz, srgb, n) in cells.items():
        if len(seen) >= cfg.min_views:
            out[key] = (sxyz / n, np.rint(srgb / n), len(seen))
    return out


def as_dict(cloud, voxel_m):
    keys = np.floor(cloud.xyz.astype(np.float64) / voxel_m).astype(np.int64)
    return {
        tuple(k): (p, c, n)
        for k, p, c, n in zip(keys, cloud.xyz, cloud.rgb, cloud.views, strict=True)
    }


def make_frames(rng, n_frames, intr, color_intr=None, holes=0.2):
    color_intr = color_intr or intr
    frames = []
    for _ in range(n_frames):
        depth = rng.uniform(0.5, 2.5, size=(intr.height, intr.width))
        depth[rng.random(depth.shape) < holes] = 0.0
        color = rng.integers(0, 256, size=(color_intr.height, color_intr.width, 3), dtype=np.uint8)
        frames.append((depth, color, random_pose(rng)))
    return frames


def check_against_reference(frames, intr, color_intr, cfg):
    fusion = VoxelFusion(cfg, intr, color_intr)
    for depth, color, pose in frames:
        fusion.add_frame(depth, color, pose)
    cloud = fusion.result()
    ref = reference_fusion(frames, intr, color_intr if color_intr is not None else intr, cfg)
    assert len(ref) > 20, "test data must overlap enough to keep some voxels"
    # Keys are recomputed from the mean point, which lies inside its voxel.
    got = as_dict(cloud, cfg.voxel_m)
    assert set(got) == set(ref)
    for key, (p, c, n) in ref.items():
        gp, gc, gn = got[key]
        np.testing.assert_allclose(gp, p, atol=1e-5)
        np.testing.assert_array_equal(gc, c)
        assert gn == n
    return cloud


@pytest.mark.parametrize("min_views", [1, 2, 3])
def test_fusion_matches_dict_reference(min_views):
    rng = np.random.default_rng(0)
    intr = Intrinsics(20.0, 22.0, 7.5, 5.5, 16, 12)
    frames = make_frames(rng, 5, intr)
    cfg = FusionConfig(voxel_m=0.15, min_views=min_views, max_depth_m=2.2, merge_every_frames=2)
    check_against_reference(frames, intr, None, cfg)


def test_fusion_with_stride_and_separate_colour_camera():
    rng = np.random.default_rng(1)
    intr = Intrinsics(20.0, 20.0, 8.0, 6.0, 16, 12)
    color_intr = Intrinsics(30.0, 29.0, 12.2, 9.1, 25, 19)
    frames = make_frames(rng, 8, intr, color_intr)
    cfg = FusionConfig(voxel_m=0.2, min_views=2, pixel_stride=2, merge_every_frames=3)
    check_against_reference(frames, intr, color_intr, cfg)


def test_merge_schedule_does_not_change_the_result():
    rng = np.random.default_rng(2)
    intr = Intrinsics(20.0, 20.0, 8.0, 6.0, 16, 12)
    frames = make_frames(rng, 7, intr)
    clouds = []
    for every in (1, 3, 100):
        fusion = VoxelFusion(FusionConfig(voxel_m=0.1, merge_every_frames=every), intr)
        for frame in frames:
            fusion.add_frame(*frame)
        clouds.append(fusion.result())
    for c in clouds[1:]:
        np.testing.assert_array_equal(c.views, clouds[0].views)
        np.testing.assert_array_equal(c.rgb, clouds[0].rgb)
        np.testing.assert_allclose(c.xyz, clouds[0].xyz, atol=1e-6)


def test_point_seen_by_one_frame_only_is_dropped():
    intr = Intrinsics(40.0, 40.0, 15.5, 11.5, 32, 24)
    wall = np.full((24, 32), 2.0)
    color = np.full((24, 32, 3), 120, np.uint8)
    frames = []
    for i in range(3):
        pose = np.eye(4)
        pose[0, 3] = 0.01 * i
        frames.append((wall.copy(), color, pose))
    # Depth outliers in one frame only: a single point and a 3 x 3 patch (several points per
    # voxel: still ONE view) floating 1 m in front of the wall.
    frames[1][0][3, 3] = 1.0
    frames[1][0][10:13, 14:17] = 1.0
    for min_views, expect_outlier in ((2, False), (1, True)):
        fusion = VoxelFusion(FusionConfig(voxel_m=0.1, min_views=min_views), intr)
        for frame in frames:
            fusion.add_frame(*frame)
        cloud = fusion.result()
        near = np.abs(cloud.xyz[:, 2] - 1.0) < 0.05
        assert bool(near.any()) is expect_outlier
        wall_pts = np.abs(cloud.xyz[:, 2] - 2.0) < 0.02
        assert wall_pts.sum() > 20
        assert near.sum() + wall_pts.sum() == len(cloud)


def test_coarse_cloud_is_a_subsample():
    rng = np.random.default_rng(3)
    intr = Intrinsics(20.0, 20.0, 8.0, 6.0, 16, 12)
    fusion = VoxelFusion(FusionConfig(voxel_m=0.05, min_views=1), intr)
    for frame in make_frames(rng, 3, intr):
        fusion.add_frame(*frame)
    fine = fusion.result()
    coarse = fine.subsampled(0.3)
    assert 0 < len(coarse) < len(fine)
    assert coarse.xyz.dtype == np.float32 and coarse.rgb.dtype == np.uint8
    lo, hi = fine.xyz.min(0), fine.xyz.max(0)
    assert np.all(coarse.xyz >= lo - 1e-6) and np.all(coarse.xyz <= hi + 1e-6)


def test_config_rejects_nonsense():
    with pytest.raises(ValueError):
        FusionConfig(voxel_m=0)
    with pytest.raises(ValueError):
        FusionConfig(min_views=0)
    with pytest.raises(ValueError):
        FusionConfig(min_depth_m=5.0, max_depth_m=4.0)
