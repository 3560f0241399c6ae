"""Fixtures of the build tests: the per-point crop reference and small hand-made scenes."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from cgisnet.geometry import Intrinsics


def load_helper(name: str):
    """A helper module of this folder, by file path (tests have no packages here)."""
    path = Path(__file__).with_name(f"{name}.py")
    spec = importlib.util.spec_from_file_location(f"cgisnet_tests_build_{name}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session")
def ref():
    """The slow per-point reference of the crop recipes."""
    return load_helper("crop_reference")


@pytest.fixture(scope="session")
def checks():
    """Independent re-computations of the build's rules from its artifacts."""
    return load_helper("manifest_checks")


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Camera-to-world pose (x right, y down, z forward) looking from eye at target."""
    eye, target, up = (np.asarray(v, np.float64) for v in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([x, y, z], axis=1)
    pose[:3, 3] = eye
    return pose


def box_room(rng, n=4000, size=(4.0, 3.0, 2.5)):
    """Points on the walls, floor and ceiling of a box room plus a box inside; rgb, NYU40 labels."""
    sx, sy, sz = size
    pts = []
    for axis, extent in ((0, sx), (1, sy), (2, sz)):
        for side in (0.0, extent):
            p = rng.uniform(0, 1, (n // 6, 3)) * np.array(size)
            p[:, axis] = side
            pts.append(p)
    inner = rng.uniform(0, 1, (n // 6, 3)) * np.array([0.6, 0.6, 0.8]) + np.array([1.6, 1.2, 0.0])
    pts.append(inner)
    xyz = np.concatenate(pts).astype(np.float32)
    rgb = rng.integers(0, 256, (len(xyz), 3)).astype(np.uint8)
    label = rng.choice(np.array([0, 1, 2, 3, 5, 39]), len(xyz)).astype(np.int32)
    return xyz, rgb, label


def render_depth(xyz_world, pose, intr: Intrinsics, splat: int = 2) -> np.ndarray:
    """A depth map of the points by a z-buffer with small square splats (holes stay 0)."""
    r, t = pose[:3, :3], pose[:3, 3]
    cam = (xyz_world.astype(np.float64) - t) @ r
    cam = cam[cam[:, 2] > 0.05]
    u = np.floor(intr.fx * cam[:, 0] / cam[:, 2] + intr.cx + 0.5).astype(int)
    v = np.floor(intr.fy * cam[:, 1] / cam[:, 2] + intr.cy + 0.5).astype(int)
    depth = np.full((intr.height, intr.width), np.inf)
    for du in range(-splat, splat + 1):
        for dv in range(-splat, splat + 1):
            uu, vv = u + du, v + dv
            ok = (uu >= 0) & (uu < intr.width) & (vv >= 0) & (vv < intr.height)
            np.minimum.at(depth, (vv[ok], uu[ok]), cam[ok, 2])
    depth[~np.isfinite(depth)] = 0.0
    return depth.astype(np.float32)


@pytest.fixture(scope="session")
def scene():
    """Helpers to make small hand-made scenes: look_at, box_room, render_depth, make_scan."""
    return SimpleNamespace(
        look_at=look_at, box_room=box_room, render_depth=render_depth, make_scan=make_scan
    )


@pytest.fixture
def small_camera() -> Intrinsics:
    return Intrinsics(fx=30.0, fy=30.0, cx=19.5, cy=14.5, width=40, height=30)


def make_scan(parent: Path, name: str, seed: int, n_frames: int = 61, room=(4.0, 3.0, 2.5)):
    """A small ScanNet-export scan: box-room mesh vertices with labels, frames along a loop.

    Depth is a z-buffer render of the mesh vertices (so crops are meaningful); colour is flat.
    Returns the scan folder.
    """
    from cgisnet.scannet import write_frame, write_intrinsics, write_labels_ply, write_mesh_ply

    rng = np.random.default_rng(seed)
    scan = parent / name
    xyz, rgb, label = box_room(rng, 30000, room)
    write_mesh_ply(scan / f"{name}_vh_clean.ply", xyz, rgb)
    write_labels_ply(scan / f"{name}_vh_clean_2.labels.ply", xyz, rgb, label.astype(np.uint16))
    depth_cam = Intrinsics(fx=60.0, fy=60.0, cx=39.5, cy=29.5, width=80, height=60)
    color_cam = Intrinsics(fx=30.0, fy=30.0, cx=19.5, cy=14.5, width=40, height=30)
    write_intrinsics(scan, color_cam, depth_cam)
    centre = np.array(room) / 2
    for i in range(n_frames):
        a = 2 * np.pi * i / n_frames
        eye = centre + np.array([1.2 * np.cos(a), 0.8 * np.sin(a), -0.1])
        target = centre + np.array([1.5 * np.cos(a + 1.2), 1.0 * np.sin(a + 1.2), -0.3])
        pose = look_at(eye, target)
        depth = render_depth(xyz, pose, depth_cam, splat=1)
        write_frame(
            scan, i, np.zeros((30, 40, 3), np.uint8), np.rint(depth * 1000).astype(np.uint16), pose
        )
    return scan


@pytest.fixture(scope="session")
def mini_world(tmp_path_factory) -> Path:
    """A 4-scan ScanNet-layout root (scans/, split lists) built from `make_scan` (read-only)."""
    from cgisnet.scannet import write_split

    root = tmp_path_factory.mktemp("mini_world")
    names = ["scene0000_00", "scene0000_01", "scene0001_00", "scene0002_00"]
    for k, name in enumerate(names):
        make_scan(root / "scans", name, seed=k, room=(4.0 + k, 3.0, 2.5))
    write_split(root / "scannetv2_train.txt", names[:2])
    write_split(root / "scannetv2_val.txt", names[2:3])
    write_split(root / "scannetv2_test.txt", names[3:])
    return root
