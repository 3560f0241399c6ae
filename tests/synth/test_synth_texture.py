"""The colour function: noise against a plain loop, and mesh colours agreeing with rendered ones."""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from cgisnet.geometry import Intrinsics
from cgisnet.synth.layout import generate_layout
from cgisnet.synth.primitives import mesh_parts
from cgisnet.synth.render import camera_rays, cast, render_color, surface_points
from cgisnet.synth.rescan import draw_lighting
from cgisnet.synth.texture import _LATTICE, hash2, shade, value_noise2
from cgisnet.synth.trajectory import plan_trajectory


def _noise_loop(x: float, y: float, seed: int) -> float:
    def lattice(i: int, j: int) -> float:
        return float(_LATTICE[(((i + seed * 37) & 255) << 8) | ((j + (seed >> 8) * 101) & 255)])

    def fade(t: float) -> float:
        return t * t * (3 - 2 * t)

    i, j = math.floor(x), math.floor(y)
    tx, ty = fade(x - i), fade(y - j)
    bottom = lattice(i, j) * (1 - tx) + lattice(i + 1, j) * tx
    top = lattice(i, j + 1) * (1 - tx) + lattice(i + 1, j + 1) * tx
    return bottom * (1 - ty) + top * ty


def test_value_noise_matches_plain_loop():
    rng = np.random.default_rng(0)
    x, y = rng.uniform(-50, 50, 300), rng.uniform(-50, 50, 300)
    seed = rng.integers(0, 1 << 20, 300)
    fast = value_noise2(x, y, seed)
    slow = [_noise_loop(float(a), float(b), int(s)) for a, b, s in zip(x, y, seed, strict=True)]
    np.testing.assert_allclose(fast, slow, atol=1e-5)
    assert fast.min() >= 0 and fast.max() <= 1


def test_value_noise_is_continuous_and_seeded():
    x = np.linspace(0, 20, 20001)
    n = value_noise2(x, np.full_like(x, 0.3), 5)
    assert np.abs(np.diff(n)).max() < 0.01  # smooth: no jumps between lattice cells
    assert np.abs(n - value_noise2(x, np.full_like(x, 0.3), 6)).mean() > 0.1  # seeds differ


def test_hash_is_uniform_and_decorrelated():
    i = np.arange(100000)
    h1, h2 = hash2(i, i * 0, 1), hash2(i, i * 0, 2)
    assert abs(h1.mean() - 0.5) < 0.01 and abs(h1.std() - math.sqrt(1 / 12)) < 0.01
    assert abs(np.corrcoef(h1, h2)[0, 1]) < 0.02
    assert np.array_equal(h1, hash2(i, i * 0, 1))


def test_mesh_colours_match_rendered_colours():
    """A pixel's colour and the colour of the mesh vertex under it come from one function."""
    layout = generate_layout("living room", np.random.default_rng(2))
    table = layout.part_table()
    rng = np.random.default_rng(3)
    light = draw_lighting(layout, rng)
    poses, _ = plan_trajectory(layout, rng, 300)
    mesh = mesh_parts(table, 0.02)
    vertex_rgb = shade(
        table, light, mesh.part, mesh.local, mesh.axis, mesh.positive, mesh.world, mesh.normal_world
    )
    tree = cKDTree(mesh.world)
    intr = Intrinsics(80.0, 80.0, 47.5, 35.5, 96, 72)
    rays = camera_rays(intr)
    diffs = []
    for pose in poses[::60]:
        hits = cast(table, pose, intr, rays)
        rgb = render_color(table, light, pose, hits).reshape(-1, 3)
        part, _, _, _, world, _ = surface_points(table, pose, hits)
        dist, idx = tree.query(world, k=1)
        same = (dist < 0.015) & (mesh.part[idx] == part)
        assert same.mean() > 0.9  # nearly every hit has a mesh vertex of its part within 1.5 cm
        diffs.append(np.abs(rgb[same] - vertex_rgb[idx[same]]).mean(axis=1))
    diffs = np.concatenate(diffs)
    assert np.median(diffs) < 0.01 and np.mean(diffs < 0.05) > 0.95
