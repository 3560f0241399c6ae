"""Hand-made ScanNet files for the scannet tests, written with plain struct / Pillow / text.

Nothing here calls cgisnet.scannet, so the readers are checked against an independent writer.
"""

from __future__ import annotations

import io
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

COLOR_W, COLOR_H = 24, 16
DEPTH_W, DEPTH_H = 12, 8
K_COLOR = np.array([[30.0, 0, 11.5, 0], [0, 31.0, 7.5, 0], [0, 0, 1, 0], [0, 0, 0, 1]], np.float32)
K_DEPTH = np.array([[15.0, 0, 5.5, 0], [0, 15.5, 3.5, 0], [0, 0, 1, 0], [0, 0, 0, 1]], np.float32)


def smooth_color(k: int) -> np.ndarray:
    """A smooth colour image (JPEG keeps it within a few levels)."""
    v, u = np.mgrid[0:COLOR_H, 0:COLOR_W]
    img = np.stack([u * 8 + 10 * k, v * 12 + 20, np.full_like(u, 128 - 5 * k)], axis=2)
    return np.clip(img, 0, 255).astype(np.uint8)


def depth_image(k: int) -> np.ndarray:
    """A depth map with zeros, small values and values above 32767 (to catch sign bugs)."""
    d = (
        np.arange(DEPTH_W * DEPTH_H, dtype=np.int64).reshape(DEPTH_H, DEPTH_W) * 997 + 13 * k
    ) % 65536
    d[0, 0] = 0
    d[-1, -1] = 65535
    return d.astype(np.uint16)


def pose_of(k: int) -> np.ndarray:
    """A rigid camera-to-world pose: rotation about z by 10k degrees, translation (k, 2k, 1)."""
    a = np.deg2rad(10.0 * k)
    p = np.eye(4)
    p[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    p[:3, 3] = [0.5 * k, 0.25 * k, 1.0]
    return p


def jpeg_bytes(color: np.ndarray, quality: int = 95) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(color).save(buf, format="JPEG", quality=quality)
    return buf.getvalue()


@dataclass
class SensLayout:
    """Where things are in a hand-made .sens file."""

    path: Path
    frame_offsets: list[int] = field(default_factory=list)
    """Byte offset of each frame record."""
    color_sizes: list[int] = field(default_factory=list)
    depth_sizes: list[int] = field(default_factory=list)
    end_of_frames: int = 0
    poses: list[np.ndarray] = field(default_factory=list)
    colors: list[np.ndarray] = field(default_factory=list)
    color_jpegs: list[bytes] = field(default_factory=list)
    depths: list[np.ndarray] = field(default_factory=list)


def write_hand_sens(
    path: Path,
    num_frames: int = 4,
    invalid: tuple[int, ...] = (),
    imu_block: bool = True,
    depth_override: dict[int, bytes] | None = None,
    color_override: dict[int, bytes] | None = None,
    version: int = 4,
) -> SensLayout:
    """A version-4 .sens written field by field with struct.pack (docs/paper.md Appendix layout)."""
    layout = SensLayout(path)
    with open(path, "wb") as f:
        f.write(struct.pack("<I", version))
        name = b"HandMadeSensor"
        f.write(struct.pack("<Q", len(name)) + name)
        for m in (K_COLOR, np.eye(4), K_DEPTH, np.eye(4)):
            f.write(struct.pack("<16f", *np.asarray(m, np.float32).ravel()))
        f.write(struct.pack("<ii", 2, 1))
        f.write(struct.pack("<4I", COLOR_W, COLOR_H, DEPTH_W, DEPTH_H))
        f.write(struct.pack("<f", 1000.0))
        f.write(struct.pack("<Q", num_frames))
        for k in range(num_frames):
            pose = np.full((4, 4), -np.inf) if k in invalid else pose_of(k)
            color = smooth_color(k)
            depth = depth_image(k)
            c = (color_override or {}).get(k, jpeg_bytes(color))
            d = (depth_override or {}).get(k, zlib.compress(depth.astype("<u2").tobytes()))
            layout.frame_offsets.append(f.tell())
            f.write(struct.pack("<16f", *pose.astype(np.float32).ravel()))
            f.write(struct.pack("<4Q", 1000 * k + 1, 1000 * k + 2, len(c), len(d)))
            f.write(c)
            f.write(d)
            layout.color_sizes.append(len(c))
            layout.depth_sizes.append(len(d))
            layout.poses.append(pose.astype(np.float32).astype(np.float64))
            layout.colors.append(color)
            layout.color_jpegs.append(c)
            layout.depths.append(depth)
        layout.end_of_frames = f.tell()
        if imu_block:
            f.write(struct.pack("<Q", 0))
    return layout


@pytest.fixture
def hand_sens(tmp_path: Path) -> SensLayout:
    """A 4-frame hand-made .sens in its own scan folder `scene0007_01/`, frame 2 with -inf pose."""
    scan_dir = tmp_path / "scene0007_01"
    scan_dir.mkdir()
    return write_hand_sens(scan_dir / "scene0007_01.sens", invalid=(2,))


PLY_ASCII_MESH = """ply
format ascii 1.0
comment hand-made
element vertex 4
property float x
property float y
property float z
property uchar red
property uchar green
property uchar blue
property uchar alpha
element face 2
property list uchar int vertex_indices
end_header
0 0 0 255 0 0 255
1 0 0 0 255 0 255
0 1 0 0 0 255 255
1 1 0.5 10 20 30 255
3 0 1 2
3 1 3 2
"""


class Hand:
    """The helpers above, handed to tests through the `hand` fixture (tests cannot import conftest)."""

    COLOR_W, COLOR_H, DEPTH_W, DEPTH_H = COLOR_W, COLOR_H, DEPTH_W, DEPTH_H
    K_COLOR, K_DEPTH = K_COLOR, K_DEPTH
    PLY_ASCII_MESH = PLY_ASCII_MESH
    smooth_color = staticmethod(smooth_color)
    depth_image = staticmethod(depth_image)
    pose_of = staticmethod(pose_of)
    jpeg_bytes = staticmethod(jpeg_bytes)
    write_hand_sens = staticmethod(write_hand_sens)


@pytest.fixture
def hand() -> type[Hand]:
    return Hand
