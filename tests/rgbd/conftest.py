"""A tiny synthetic RGB-D sequence (a camera inside a box room) and writers for each source layout."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from scipy.spatial.transform import Rotation

from cgisnet.geometry import Intrinsics

HALF_M = np.array([2.0, 1.2, 1.8])  # the room is the box |x| <= 2, |y| <= 1.2, |z| <= 1.8
WALL_COLOURS = np.array(
    [[200, 40, 40], [40, 200, 40], [40, 40, 200], [200, 200, 40], [200, 40, 200], [40, 200, 200]],
    dtype=np.float64,
)
OUTLIER_PIXELS = ((10, 12), (20, 30))  # (v, u) of frame 0 given a depth of 0.5 m (noise)


@dataclass
class SynthFrame:
    pose: np.ndarray
    color: np.ndarray  # uint8 (H, W, 3)
    depth_mm: np.ndarray  # uint16 (H, W)


def render_box(pose: np.ndarray, intr: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Colour and depth (mm) of the box room seen from `pose` (ray casting, exact)."""
    v, u = np.mgrid[0 : intr.height, 0 : intr.width].astype(np.float64)
    rays_cam = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], -1)
    rays = rays_cam @ pose[:3, :3].T
    origin = pose[:3, 3]
    with np.errstate(divide="ignore"):
        t_axis = np.where(rays > 0, (HALF_M - origin) / rays, (-HALF_M - origin) / rays)
    axis = np.argmin(t_axis, axis=-1)
    t = np.take_along_axis(t_axis, axis[..., None], -1)[..., 0]  # z-depth, since rays_cam z = 1
    hit = origin + t[..., None] * rays
    side = (np.take_along_axis(rays, axis[..., None], -1)[..., 0] > 0).astype(int)
    base = WALL_COLOURS[axis * 2 + side]
    checker = (np.floor(hit * 2.5).sum(-1) % 2)[..., None]  # 40 cm squares: texture for colour
    color = np.clip(base * (0.6 + 0.4 * checker), 0, 255).astype(np.uint8)
    depth_mm = np.rint(t * 1000).astype(np.uint16)
    return color, depth_mm


def box_poses(n: int) -> list[np.ndarray]:
    poses = []
    for i in range(n):
        pose = np.eye(4)
        pose[:3, :3] = Rotation.from_euler(
            "yx", [i * 40.0, 5.0 * (i % 3 - 1)], degrees=True
        ).as_matrix()
        pose[:3, 3] = [0.3 * np.cos(i), 0.1 * (i % 2), 0.3 * np.sin(i)]
        poses.append(pose)
    return poses


@dataclass
class BoxSequence:
    intr: Intrinsics
    frames: list[SynthFrame]

    @staticmethod
    def on_wall(xyz: np.ndarray, tol_m: float) -> np.ndarray:
        """True for points within tol_m of one of the room's walls."""
        return np.min(np.abs(HALF_M - np.abs(xyz)), axis=1) < tol_m

    @staticmethod
    def wall_colour(xyz: np.ndarray, corner_m: float) -> tuple[np.ndarray, np.ndarray]:
        """Base colour of the nearest wall per point, and whether no second wall is within corner_m."""
        gap = np.abs(HALF_M - np.abs(xyz))
        axis = np.argmin(gap, axis=1)
        side = (np.take_along_axis(xyz, axis[:, None], 1)[:, 0] > 0).astype(int)
        unambiguous = np.sort(gap, axis=1)[:, 1] > corner_m
        return WALL_COLOURS[axis * 2 + side], unambiguous

    # ---- writers, one per source layout ----
    def write_images_depth_poses(self, root: Path, colour_format: str = "JPEG") -> Path:
        (root / "images").mkdir(parents=True)
        (root / "depth").mkdir()
        ext = "jpg" if colour_format == "JPEG" else "png"
        lines = []
        for k, f in enumerate(self.frames):
            name = f"{3 + 2 * k:05d}"  # gaps in the numbering, as in hololens-office
            Image.fromarray(f.color).save(root / "images" / f"{name}.{ext}", format=colour_format)
            Image.fromarray(f.depth_mm).save(root / "depth" / f"{name}.png")
            lines.append(" ".join(f"{x:.18e}" for x in f.pose.ravel()))
        (root / "poses.txt").write_text("\n".join(lines) + "\n")
        np.savetxt(root / "K.txt", self.intr.matrix)
        return root

    def write_7scenes(self, root: Path, split_after: int = 3) -> Path:
        for k, f in enumerate(self.frames):
            seq = root / f"seq-{1 + (k >= split_after):02d}"
            seq.mkdir(parents=True, exist_ok=True)
            stem = seq / f"frame-{k - split_after * (k >= split_after):06d}"
            Image.fromarray(f.color).save(f"{stem}.color.png")
            depth = f.depth_mm.copy()
            depth[::7, ::5] = 65535  # 7-Scenes' "no depth" value
            Image.fromarray(depth).save(f"{stem}.depth.png")
            np.savetxt(f"{stem}.pose.txt", f.pose)
        return root

    def write_tum(self, root: Path) -> Path:
        (root / "rgb").mkdir(parents=True)
        (root / "depth").mkdir()
        rgb_lines, depth_lines, gt_lines = ["# color images"], ["# depth maps"], ["# ground truth"]
        t0 = 1305031102.0
        for k, f in enumerate(self.frames):
            t = t0 + k / 30.0
            Image.fromarray(f.color).save(root / "rgb" / f"{t:.6f}.png")
            raw = (f.depth_mm.astype(np.uint32) * 5).astype(np.uint16)  # 5000 units per metre
            Image.fromarray(raw).save(root / "depth" / f"{t + 0.004:.6f}.png")
            rgb_lines.append(f"{t:.6f} rgb/{t:.6f}.png")
            depth_lines.append(f"{t + 0.004:.6f} depth/{t + 0.004:.6f}.png")
            q = Rotation.from_matrix(f.pose[:3, :3]).as_quat()  # x y z w
            tx, ty, tz = f.pose[:3, 3]
            gt_lines.append(
                f"{t + 0.001:.6f} {tx:.9f} {ty:.9f} {tz:.9f} " + " ".join(f"{c:.9f}" for c in q)
            )
        # A colour image with no depth near it: must be skipped with a reason.
        t_lonely = t0 + len(self.frames) / 30.0 + 1.0
        Image.fromarray(self.frames[0].color).save(root / "rgb" / f"{t_lonely:.6f}.png")
        rgb_lines.append(f"{t_lonely:.6f} rgb/{t_lonely:.6f}.png")
        for name, lines in (("rgb", rgb_lines), ("depth", depth_lines), ("groundtruth", gt_lines)):
            (root / f"{name}.txt").write_text("\n".join(lines) + "\n")
        return root

    def write_scannet_export(self, root: Path, color_scale: int = 2) -> Path:
        """An export whose colour images are `color_scale` × the depth size (as in ScanNet)."""
        from cgisnet import scannet

        cintr = self.intr.scaled(self.intr.width * color_scale, self.intr.height * color_scale)
        for k, f in enumerate(self.frames):
            color, _ = render_box(f.pose, cintr)
            scannet.write_frame(root, k, color, f.depth_mm, f.pose)
        scannet.write_intrinsics(root, cintr, self.intr)
        return root


@pytest.fixture(scope="session")
def box_sequence() -> BoxSequence:
    """Six frames at 64 × 48 from inside a box room, with two depth outliers in frame 0."""
    # The 7-Scenes / TUM default intrinsics at 640 × 480, scaled, are tested elsewhere; here a
    # camera whose K equals 7-Scenes' default scaled to 64 x 48.
    intr = Intrinsics(585.0, 585.0, 320.0, 240.0, 640, 480).scaled(64, 48)
    frames = []
    for pose in box_poses(6):
        color, depth = render_box(pose, intr)
        frames.append(SynthFrame(pose, color, depth))
    for v, u in OUTLIER_PIXELS:
        frames[0].depth_mm[v, u] = 500
    return BoxSequence(intr, frames)
