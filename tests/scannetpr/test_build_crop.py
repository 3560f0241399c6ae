"""Both crop recipes against per-point reference loops, on small hand-made scenes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cgisnet.geometry import backproject_depth, invert_pose, transform_points
from cgisnet.scannetpr.config import BuildConfig
from cgisnet.scannetpr.crop import (
    crop_frame,
    depth_aabb,
    visible_mask,
    zbuffer_mask,
)


def _frame(rng, scene, camera, eye=(0.5, 0.4, 1.3), target=(3.0, 2.5, 1.0), n=4000, splat=0):
    xyz, rgb, label = scene.box_room(rng, n)
    pose = scene.look_at(eye, target)
    depth = scene.render_depth(xyz, pose, camera, splat)
    return xyz, rgb, label, pose, depth


def test_depth_aabb_is_the_box_of_the_back_projection(small_camera, ref):
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.3, 5.0, (small_camera.height, small_camera.width)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.3] = 0
    pts, _ = backproject_depth(depth, small_camera)
    lo, hi = depth_aabb(depth, small_camera)
    np.testing.assert_array_equal(lo, pts.min(axis=0))
    np.testing.assert_array_equal(hi, pts.max(axis=0))
    rlo, rhi = ref.depth_box(depth, small_camera, 3.0)
    lo, hi = depth_aabb(depth, small_camera, 3.0)
    np.testing.assert_allclose(lo, rlo, atol=1e-12)
    np.testing.assert_allclose(hi, rhi, atol=1e-12)
    assert depth_aabb(np.zeros_like(depth), small_camera) is None


@pytest.mark.parametrize("recipe", ["official", "visible"])
def test_crop_matches_per_point_reference(recipe, small_camera, scene, ref):
    rng = np.random.default_rng(2)
    xyz, rgb, label, pose, depth = _frame(rng, scene, small_camera, n=15000)
    cfg = BuildConfig(crop=recipe, sphere_radius_m=1.5, grid_m=0.1)
    got = crop_frame(xyz, rgb, label, pose, depth, small_camera, cfg)
    want = ref.crop(xyz, rgb, label, pose, depth, small_camera, cfg)
    assert got is not None and want is not None
    p, c, lab, centroid = want
    assert len(got.points_camera) == len(p) > 50
    np.testing.assert_allclose(got.points_camera, p, atol=1e-5)
    np.testing.assert_array_equal(got.rgb, c)
    np.testing.assert_array_equal(got.label, lab)
    np.testing.assert_allclose(got.centroid_camera, centroid, atol=1e-6)
    world = pose[:3, :3] @ centroid + pose[:3, 3]
    np.testing.assert_allclose(got.centroid_world, world, atol=1e-6)
    assert got.points_camera.dtype == np.float32 and got.label.dtype == np.int32


def test_official_keeps_what_is_behind_walls_and_visible_does_not(small_camera, scene):
    rng = np.random.default_rng(3)
    xyz, rgb, label, pose, depth = _frame(rng, scene, small_camera, n=20000, splat=1)
    # A hidden cube behind the room's far wall (x = 4), inside the depth box in camera frame.
    hidden = rng.uniform(0, 1, (400, 3)) * 0.3 + np.array([4.02, 2.3, 1.0])
    all_xyz = np.concatenate([xyz, hidden.astype(np.float32)])
    all_rgb = np.concatenate([rgb, np.zeros((400, 3), np.uint8)])
    all_lab = np.concatenate([label, np.full(400, 7, np.int32)])
    cam = transform_points(invert_pose(pose), hidden)
    lo, hi = depth_aabb(depth, small_camera)
    in_box = np.all((cam >= lo) & (cam <= hi), axis=1)
    assert in_box.sum() > 50  # the official box contains (much of) it
    cfg = BuildConfig(crop="visible", visible_far_m=8.0)
    cam_all = transform_points(invert_pose(pose), all_xyz)
    keep = visible_mask(cam_all, depth, small_camera, 0.1, 8.0, 0.05, 0.01)
    assert not keep[-400:].any() and keep[:-400].sum() > 100
    # Label 7 marks the hidden cube (the room has no 7): official keeps it, visible does not.
    wide = dataclasses.replace(cfg, sphere_radius_m=10.0)
    vis = crop_frame(all_xyz, all_rgb, all_lab, pose, depth, small_camera, wide)
    off = crop_frame(
        all_xyz,
        all_rgb,
        all_lab,
        pose,
        depth,
        small_camera,
        dataclasses.replace(wide, crop="official"),
    )
    assert 7 in off.label and 7 not in vis.label


def test_visible_keeps_no_point_behind_the_depth(small_camera, scene, ref):
    rng = np.random.default_rng(4)
    xyz, _, _, pose, depth = _frame(rng, scene, small_camera)
    cam = transform_points(invert_pose(pose), xyz)
    keep = visible_mask(cam, depth, small_camera, 0.1, 4.0, 0.05, 0.01)
    assert keep.sum() > 100
    want = [ref.is_visible(p, depth, small_camera, 0.1, 4.0, 0.05, 0.01) for p in cam]
    np.testing.assert_array_equal(keep, want)
    for p in cam[keep]:
        u, v = ref.pixel_of(p, small_camera)
        d = depth[v, u]
        assert d > 0 and p[2] < d + 0.05 + 0.01 * d and 0.1 <= p[2] <= 4.0


def test_zbuffer_matches_reference(small_camera, scene, ref):
    rng = np.random.default_rng(5)
    xyz, _, _, pose, _ = _frame(rng, scene, small_camera)
    cam = transform_points(invert_pose(pose), xyz)
    got = zbuffer_mask(cam, small_camera, 0.1, 4.0, 0.05)
    np.testing.assert_array_equal(got, ref.zbuffer_visible(cam, small_camera, 0.1, 4.0, 0.05))
    assert 0 < got.sum() < len(cam)
    cfg = BuildConfig(crop="visible")
    assert (
        crop_frame(
            xyz,
            np.zeros_like(xyz, np.uint8),
            np.zeros(len(xyz), np.int32),
            pose,
            None,
            small_camera,
            cfg,
        )
        is not None
    )


def test_empty_crops_are_none(small_camera, scene):
    rng = np.random.default_rng(6)
    xyz, rgb, label, pose, depth = _frame(rng, scene, small_camera)
    cfg = BuildConfig()
    assert crop_frame(xyz, rgb, label, pose, np.zeros_like(depth), small_camera, cfg) is None
    away = scene.look_at((0.5, 0.4, 1.3), (-3.0, -2.0, 1.0))  # looking out of the room
    vis = dataclasses.replace(cfg, crop="visible")
    assert crop_frame(xyz, rgb, label, away, depth, small_camera, vis) is None
    big = dataclasses.replace(cfg, min_points=10**6)
    assert crop_frame(xyz, rgb, label, pose, depth, small_camera, big) is None


def test_crop_is_deterministic_and_order_preserving(small_camera, scene):
    rng = np.random.default_rng(7)
    xyz, rgb, label, pose, depth = _frame(rng, scene, small_camera)
    cfg = BuildConfig()
    a = crop_frame(xyz, rgb, label, pose, depth, small_camera, cfg)
    b = crop_frame(xyz.copy(), rgb, label, pose, depth, small_camera, cfg)
    assert a.points_camera.tobytes() == b.points_camera.tobytes()
    assert a.centroid_world.tobytes() == b.centroid_world.tobytes()
