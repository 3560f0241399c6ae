"""Posed RGB-D layouts: detection and one reader per layout (each returns an `RGBDSequence`).

- `scannet`: a SensReader export folder (`color/<i>.jpg`, `depth/<i>.png`, `pose/<i>.txt`,
  `intrinsic/`, optional `<scan>.txt` info file).
- `7scenes`: `[seq-XX/]frame-XXXXXX.color.{png,jpg}`, `.depth.png` (uint16 mm, 65535 = invalid),
  `.pose.txt` (4 × 4 camera-to-world); intrinsics fx = fy = 585, cx = 320, cy = 240 unless given.
- `tum`: `rgb.txt`, `depth.txt`, `groundtruth.txt` (see `cgisnet.rgbd.tum`).
- `images-depth-poses`: `images/*.{jpg,png}`, `depth/<same name>.png` (uint16 mm), `poses.txt`
  (one row-major 4 × 4 per line, in sorted image-name order) and `K.txt` (3 × 3).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path

import numpy as np

from cgisnet.io.errors import ConfigError, FormatError
from cgisnet.rgbd.sequence import (
    CameraSpec,
    RGBDSequence,
    SourceFrame,
    intrinsics_matrix,
    parse_numbers,
    read_matrix_file,
    read_pose_file,
)
from cgisnet.rgbd.tum import read_tum

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")
SEVEN_SCENES_K = intrinsics_matrix(585.0, 585.0, 320.0, 240.0)


def _is_scannet(root: Path) -> bool:
    return all((root / d).is_dir() for d in ("color", "depth", "pose"))


def _is_images_depth_poses(root: Path) -> bool:
    return (
        (root / "images").is_dir() and (root / "depth").is_dir() and (root / "poses.txt").is_file()
    )


def _is_tum(root: Path) -> bool:
    return all((root / f).is_file() for f in ("rgb.txt", "depth.txt", "groundtruth.txt"))


def _seven_scenes_colors(root: Path) -> list[Path]:
    found = [*root.glob("frame-*.color.*"), *root.glob("seq-*/frame-*.color.*")]
    return sorted(p for p in found if p.suffix.lower() in IMAGE_SUFFIXES)


def _is_seven_scenes(root: Path) -> bool:
    return bool(_seven_scenes_colors(root))


# name -> (test, what the test looks for, for the error message); tried in this order.
DETECTORS: dict[str, tuple[Callable[[Path], bool], str]] = {
    "scannet": (_is_scannet, "color/ depth/ pose/ folders (a ScanNet SensReader export)"),
    "images-depth-poses": (
        _is_images_depth_poses,
        "images/ depth/ folders and poses.txt (+ K.txt)",
    ),
    "tum": (_is_tum, "rgb.txt, depth.txt and groundtruth.txt (TUM RGB-D)"),
    "7scenes": (
        _is_seven_scenes,
        "frame-XXXXXX.color.png|jpg files, at the top or in seq-XX/ (7-Scenes)",
    ),
}
LAYOUTS = tuple(DETECTORS)


def detect_layout(root: Path) -> str:
    """The layout of `root`; FormatError listing what was looked for when none matches."""
    root = Path(root)
    if not root.is_dir():
        raise FormatError(root, "source", "an existing folder holding a posed RGB-D sequence")
    matches = [name for name, (test, _) in DETECTORS.items() if test(root)]
    if not matches:
        looked_for = "; ".join(f"{name}: {what}" for name, (_, what) in DETECTORS.items())
        entries = sorted(p.name for p in root.iterdir())[:12]
        raise FormatError(root, "layout", f"one of [{looked_for}]", found=f"entries {entries}")
    if len(matches) > 1:
        log.warning("%s matches layouts %s; using %s (pass --layout)", root, matches, matches[0])
    return matches[0]


def read_images_depth_poses(root: Path) -> RGBDSequence:
    """The `images/ depth/ poses.txt K.txt` layout (e.g. the HoloLens office sequence)."""
    images = sorted(p for p in (root / "images").iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not images:
        raise FormatError(root / "images", "files", "colour images (*.jpg, *.jpeg, *.png)", "none")
    poses_path = root / "poses.txt"
    try:
        text = poses_path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise FormatError(poses_path, "file", "text, one 4x4 pose per line", str(exc)) from exc
    lines = [(n, s) for n, s in enumerate(text.splitlines(), 1) if s.strip()]
    lines = [(n, s) for n, s in lines if not s.lstrip().startswith("#")]
    if len(lines) != len(images):
        raise FormatError(
            poses_path,
            "line count",
            f"one pose line per image in {root / 'images'} ({len(images)} images)",
            found=f"{len(lines)} pose lines",
        )
    frames = []
    for image, (line_no, text) in zip(images, lines, strict=True):
        pose, problem = None, None
        try:
            values = parse_numbers(text)
        except ValueError as exc:
            values, problem = [], ("unreadable pose", f"{poses_path} line {line_no}: {exc}")
        if problem is None and len(values) != 16:
            detail = f"{poses_path} line {line_no}: expected 16 numbers, found {len(values)}"
            problem = ("unreadable pose", detail)
        if problem is None:
            pose = np.asarray(values, dtype=np.float64).reshape(4, 4)
        depth = root / "depth" / f"{image.stem}.png"
        if problem is None and not depth.is_file():
            problem = ("missing depth", f"{depth} does not exist")
        frames.append(
            SourceFrame(image.stem, image, depth, pose, f"poses.txt line {line_no}", problem)
        )
    k_path = root / "K.txt"
    if not k_path.is_file():
        raise FormatError(k_path, "file", "the 3x3 intrinsic matrix of the images (K.txt)")
    k = read_matrix_file(k_path, "K")[:3, :3]
    return RGBDSequence("images-depth-poses", root, tuple(frames), CameraSpec(k, None, "K.txt"))


def read_seven_scenes(root: Path) -> RGBDSequence:
    """7-Scenes: every `seq-XX` in name order, one sequence (they share a world frame)."""
    frames = []
    for color in _seven_scenes_colors(root):
        stem = color.name.split(".")[0]  # frame-000000
        rel = color.parent.relative_to(root)
        name = stem if rel == Path(".") else f"{rel.as_posix()}/{stem}"
        depth = color.with_name(f"{stem}.depth.png")
        pose_path = color.with_name(f"{stem}.pose.txt")
        pose, problem = read_pose_file(pose_path)
        if problem is None and not depth.is_file():
            problem = ("missing depth", f"{depth} does not exist")
        frames.append(
            SourceFrame(name, color, depth, pose, pose_path.relative_to(root).as_posix(), problem)
        )
    return RGBDSequence(
        "7scenes",
        root,
        tuple(frames),
        CameraSpec(
            SEVEN_SCENES_K, (640, 480), "7-Scenes default camera (585, 585, 320, 240)", True
        ),
        depth_invalid_values=(65535,),
    )


def read_scannet_export(root: Path) -> RGBDSequence:
    """A SensReader export folder, read through `cgisnet.scannet` (the one ScanNet-format module)."""
    from cgisnet import scannet

    frames = []
    for i in scannet.export_frame_ids(root):
        color, depth = root / "color" / f"{i}.jpg", root / "depth" / f"{i}.png"
        pose, problem = None, None
        try:
            pose = scannet.read_pose(root, i)
        except FormatError as exc:
            problem = ("unreadable pose", str(exc))
        frames.append(SourceFrame(str(i), color, depth, pose, f"pose/{i}.txt", problem))
    try:
        color_intr, depth_intr = scannet.read_intrinsics(root)
    except FileNotFoundError as exc:
        raise FormatError(
            root / "intrinsic", "intrinsic_{color,depth}.txt", "present", str(exc)
        ) from exc
    color_to_depth = np.eye(4)
    info_path = root / f"{root.name}.txt"
    if info_path.is_file():
        color_to_depth = np.asarray(scannet.read_info(info_path).color_to_depth, dtype=np.float64)
    size = (color_intr.width, color_intr.height)
    return RGBDSequence(
        "scannet",
        root,
        tuple(frames),
        CameraSpec(depth_intr.matrix, (depth_intr.width, depth_intr.height), "intrinsic/"),
        CameraSpec(color_intr.matrix, size, "intrinsic/"),
        color_to_depth=color_to_depth,
    )


def open_sequence(root: Path, layout: str = "auto", tum_max_dt_s: float = 0.02) -> RGBDSequence:
    """Read the sequence at `root` in `layout` (`auto` detects it)."""
    root = Path(root)
    if layout == "auto":
        layout = detect_layout(root)
    elif layout not in DETECTORS:
        raise ConfigError(f"unknown layout {layout!r}; choose one of {', '.join(LAYOUTS)} or auto")
    elif not DETECTORS[layout][0](root):
        raise FormatError(root, "layout", f"{layout}: {DETECTORS[layout][1]}", found="not that")
    if layout == "scannet":
        return read_scannet_export(root)
    if layout == "images-depth-poses":
        return read_images_depth_poses(root)
    if layout == "tum":
        return read_tum(root, max_dt_s=tum_max_dt_s)
    return read_seven_scenes(root)
