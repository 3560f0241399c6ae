"""The ray caster against slow, obviously correct references."""

from __future__ import annotations

import numpy as np
import pytest

from cgisnet.geometry import Intrinsics
from cgisnet.synth.layout import generate_layout
from cgisnet.synth.primitives import NUM_SHELL_PARTS, compile_parts, rotation_z
from cgisnet.synth.render import camera_rays, cast, cast_bruteforce, surface_points
from cgisnet.synth.rooms import ROOM_TYPES
from cgisnet.synth.texture import Material
from cgisnet.synth.trajectory import camera_poses

INTR = Intrinsics(40.0, 40.0, 23.5, 17.5, 48, 36)


def _random_poses(size: np.ndarray, rng: np.random.Generator, n: int) -> np.ndarray:
    xyz = rng.uniform([0.2, 0.2, 0.3], size - 0.2, (n, 3))
    return camera_poses(
        xyz, rng.uniform(-np.pi, np.pi, n), rng.uniform(-1.2, 1.2, n), rng.normal(0, 0.3, n)
    )


def _loop_reference(table, pose, intr):
    """Per pixel, per part: the textbook slab test in float64 with plain Python loops."""
    size = table["room_size"]
    z = np.zeros((intr.height, intr.width))
    part = np.zeros((intr.height, intr.width), int)
    o = pose[:3, 3]
    for v in range(intr.height):
        for u in range(intr.width):
            d = pose[:3, :3] @ np.array([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, 1.0])
            best, best_part = np.inf, -1
            for k in range(3):  # the room's walls, floor and ceiling, seen from inside
                if d[k] != 0:
                    t = ((size[k] if d[k] > 0 else 0.0) - o[k]) / d[k]
                    if t < best:
                        best, best_part = t, 2 * k + (d[k] > 0)
            for q in range(NUM_SHELL_PARTS, len(table["half"])):
                r = rotation_z(float(table["yaw"][q]))
                ol = r.T @ (o - table["center"][q])
                dl = r.T @ d
                lo, hi = -np.inf, np.inf
                for k in range(3):
                    h = float(table["half"][q][k])
                    if abs(dl[k]) < 1e-12:
                        if abs(ol[k]) > h:
                            lo, hi = np.inf, -np.inf
                        continue
                    t1, t2 = (-h - ol[k]) / dl[k], (h - ol[k]) / dl[k]
                    lo, hi = max(lo, min(t1, t2)), min(hi, max(t1, t2))
                if lo <= hi and lo > 1e-3 and lo < best:
                    best, best_part = lo, q
            z[v, u], part[v, u] = best, best_part
    return z, part


def _toy_room() -> dict[str, np.ndarray]:
    from cgisnet.synth.primitives import Part

    m = Material((0.5, 0.5, 0.5))
    objects = [
        (6, np.array([1.0, 1.5, 0.0]), 0.3, [Part(np.array([0, 0, 0.4]), np.array([0.3, 0.5, 0.4]), m)]),
        (7, np.array([2.2, 1.0, 0.0]), -0.8, [Part(np.array([0, 0, 1.0]), np.array([0.2, 0.2, 1.0]), m),
                                              Part(np.array([0.5, 0, 0.1]), np.array([0.1, 0.6, 0.1]), m)]),
    ]  # fmt: skip
    shell = [m] * NUM_SHELL_PARTS
    return compile_parts(np.array([3.0, 2.5, 2.4]), shell, objects)


def test_cast_matches_per_pixel_loop():
    table = _toy_room()
    rays = camera_rays(INTR)
    poses = _random_poses(table["room_size"], np.random.default_rng(0), 3)
    poses[0] = camera_poses(
        np.array([[0.3, 0.4, 1.2]]), np.array([0.7]), np.array([-0.3]), np.array([0.0])
    )[0]
    for pose in poses:
        hits = cast(table, pose, INTR, rays)
        z, part = _loop_reference(table, pose, INTR)
        assert np.mean(hits.part == part) > 0.995
        same = hits.part == part
        np.testing.assert_allclose(hits.z_m[same], z[same], rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("room_type", sorted(ROOM_TYPES))
def test_rect_culling_equals_bruteforce(room_type):
    """Every pixel against every box (no culling) gives the same image, also for cameras close to
    boxes (which straddle the camera plane and must be clipped, not dropped)."""
    layout = generate_layout(room_type, np.random.default_rng(7))
    table = layout.part_table()
    rays = camera_rays(INTR)
    rng = np.random.default_rng(1)
    poses = list(_random_poses(layout.size_m, rng, 4))
    for q in rng.choice(np.arange(NUM_SHELL_PARTS, len(table["half"])), 3):  # next to a box
        near = (
            table["center"][q]
            + rng.normal(0, 0.05, 3)
            + np.array([0, 0, table["half"][q][2] + 0.05])
        )
        poses.append(
            camera_poses(near[None], rng.uniform(-3, 3, 1), np.array([-1.0]), np.zeros(1))[0]
        )
    for pose in poses:
        fast, slow = cast(table, pose, INTR, rays), cast_bruteforce(table, pose, INTR, rays)
        # Parts may differ only where two coplanar faces tie (boxes of one object touching).
        np.testing.assert_allclose(fast.z_m, slow.z_m, rtol=1e-4, atol=1e-4)
        assert np.mean(fast.part == slow.part) > 0.95


def test_hit_points_lie_on_their_part():
    layout = generate_layout("office", np.random.default_rng(3))
    table = layout.part_table()
    pose = _random_poses(layout.size_m, np.random.default_rng(5), 1)[0]
    hits = cast(table, pose, INTR, camera_rays(INTR))
    part, local, axis, positive, world, normal = surface_points(table, pose, hits)
    half = table["half"][part]
    on_face = np.abs(np.abs(local[np.arange(len(part)), axis]) - half[np.arange(len(part)), axis])
    assert np.all(on_face < 2e-3)  # each hit lies on the face it reports
    boxes = part >= NUM_SHELL_PARTS
    side = local[np.arange(len(part)), axis] > 0
    assert np.array_equal(side[boxes], positive[boxes])
    inside = np.all(np.abs(local) <= half + 2e-3, axis=1)
    assert np.all(inside)
    # Normals face the camera (a surface is seen from its front side).
    view = world - pose[:3, 3]
    assert np.mean(np.einsum("ij,ij->i", view, normal) < 0) > 0.999
