"""The SensReader export layout inside a scan folder.

    color/<i>.jpg   depth/<i>.png (uint16, mm)   pose/<i>.txt (4 × 4 camera-to-world)
    intrinsic/{intrinsic,extrinsic}_{color,depth}.txt (4 × 4)

Frame numbers are the original `.sens` indices, not zero-padded; an export made with a frame skip
has gaps (0, 10, 20, …), so ids always come from the file names.
"""

from __future__ import annotations

import io
import logging
import os
from pathlib import Path

import numpy as np
from PIL import Image

from cgisnet.geometry import Intrinsics
from cgisnet.io.atomic import atomic_open, atomic_write_bytes, atomic_write_text
from cgisnet.io.errors import FormatError
from cgisnet.io.files import read_regular_text
from cgisnet.io.images import IMAGE_ERRORS
from cgisnet.scannet._io import format_matrix
from cgisnet.scannet.info import read_info

log = logging.getLogger(__name__)

COLOR_DIR, DEPTH_DIR, POSE_DIR, INTRINSIC_DIR = "color", "depth", "pose", "intrinsic"
_DEPTH_MODES = ("I;16", "I;16L", "I;16B", "I")  # how Pillow opens a 16-bit greyscale PNG
_JPEG_START = b"\xff\xd8"


def write_matrix_txt(path: str | Path, matrix: np.ndarray) -> None:
    """A matrix as text, one row per line (`-inf` allowed), in full float64 precision."""
    matrix = np.asarray(matrix, dtype=np.float64)
    if matrix.ndim != 2:
        raise ValueError(f"expected a 2-D matrix, got shape {matrix.shape}")
    atomic_write_text(path, format_matrix(matrix))


MATRIX_MAX_BYTES = 1 << 16
"""A pose or intrinsics file is a few hundred bytes: a larger one is refused before it is read
(a 200 MB pose file took 3.8 GB to parse)."""


def read_matrix_txt(path: str | Path, shape: tuple[int, int] = (4, 4)) -> np.ndarray:
    """A whitespace-separated text matrix of the given shape, float64 (non-finite values kept)."""
    path = Path(path)
    expected = f"{shape[0]}x{shape[1]} numbers"
    try:
        text = read_regular_text(path, f"a text matrix of {expected}", MATRIX_MAX_BYTES)
        if not text.strip():  # said here: numpy would only warn and return an empty array
            raise FormatError(path, "matrix", expected, "an empty file")
        m = np.loadtxt(io.StringIO(text), dtype=np.float64, ndmin=2)
    except ValueError as e:  # UnicodeDecodeError included
        if isinstance(e, FormatError):
            raise
        raise FormatError(path, "matrix", expected, str(e)) from e
    if m.shape != shape:
        raise FormatError(
            path, "matrix shape", f"{shape[0]}x{shape[1]}", f"{m.shape[0]}x{m.shape[1]}"
        )
    return m


def frame_path(scan_dir: str | Path, kind: str, index: int) -> Path:
    """Path of frame `index` of `kind` ("color", "depth" or "pose")."""
    suffix = {COLOR_DIR: ".jpg", DEPTH_DIR: ".png", POSE_DIR: ".txt"}[kind]
    return Path(scan_dir) / kind / f"{int(index)}{suffix}"


def write_frame(
    scan_dir: str | Path,
    index: int,
    color: np.ndarray | bytes,
    depth_mm: np.ndarray,
    pose: np.ndarray,
    jpeg_quality: int = 90,
    png_compress_level: int = 6,
) -> None:
    """Write frame `index`: colour JPEG (an array, or JPEG bytes copied as they are), 16-bit depth
    PNG in millimetres, and the 4 × 4 pose as text. `png_compress_level` (0–9, zlib) trades depth
    file size for speed."""
    if index < 0:
        raise ValueError(f"frame index must be >= 0, got {index}")
    if isinstance(color, bytes | bytearray | memoryview):
        color_jpeg = bytes(color)
        if not color_jpeg.startswith(_JPEG_START):
            raise ValueError("colour bytes are not a JPEG (no FF D8 start marker)")
    else:
        color = np.asarray(color)
        if color.ndim != 3 or color.shape[2] != 3 or color.dtype != np.uint8:
            raise ValueError(f"colour must be uint8 (H, W, 3), got {color.dtype} {color.shape}")
        buf = io.BytesIO()
        Image.fromarray(color).save(buf, format="JPEG", quality=jpeg_quality)
        color_jpeg = buf.getvalue()
    depth_mm = np.asarray(depth_mm)
    if depth_mm.ndim != 2 or depth_mm.dtype != np.uint16:
        raise ValueError(
            f"depth must be uint16 (H, W) millimetres, got {depth_mm.dtype} {depth_mm.shape}"
        )
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape != (4, 4):
        raise ValueError(f"pose must be 4x4, got {pose.shape}")
    # Pose last: export_frame_ids counts a frame only once colour, depth and pose all exist.
    atomic_write_bytes(frame_path(scan_dir, COLOR_DIR, index), color_jpeg)
    with atomic_open(frame_path(scan_dir, DEPTH_DIR, index), "wb") as f:
        Image.fromarray(depth_mm).save(
            f, format="PNG", compress_level=png_compress_level
        )  # mode I;16: reads back bit-exact
    write_matrix_txt(frame_path(scan_dir, POSE_DIR, index), pose)


def write_intrinsics(
    scan_dir: str | Path,
    color: Intrinsics,
    depth: Intrinsics,
    extrinsic_color: np.ndarray | None = None,
    extrinsic_depth: np.ndarray | None = None,
) -> None:
    """Write `intrinsic/{intrinsic,extrinsic}_{color,depth}.txt` (extrinsics default to identity)."""
    folder = Path(scan_dir) / INTRINSIC_DIR
    write_matrix_txt(folder / "intrinsic_color.txt", color.matrix4)
    write_matrix_txt(folder / "intrinsic_depth.txt", depth.matrix4)
    write_matrix_txt(
        folder / "extrinsic_color.txt", np.eye(4) if extrinsic_color is None else extrinsic_color
    )
    write_matrix_txt(
        folder / "extrinsic_depth.txt", np.eye(4) if extrinsic_depth is None else extrinsic_depth
    )


def _ids_in(folder: Path, suffix: str) -> set[int]:
    if not folder.is_dir():
        return set()
    ids, odd = set(), 0
    with os.scandir(folder) as entries:
        for entry in entries:
            stem, dot, ext = entry.name.rpartition(".")
            if not dot or "." + ext.lower() != suffix:
                continue
            # SensReader names are plain decimals; "0012.png" would not be found as frame 12.
            if stem.isdigit() and (stem == "0" or not stem.startswith("0")):
                ids.add(int(stem))
            else:
                odd += 1
    if odd:
        log.warning(
            "%s: ignored %d %s files not named <frame number>%s", folder, odd, suffix, suffix
        )
    return ids


def export_frame_ids(scan_dir: str | Path) -> list[int]:
    """Sorted frame ids that have all of colour, depth and pose in the export."""
    scan_dir = Path(scan_dir)
    color = _ids_in(scan_dir / COLOR_DIR, ".jpg")
    depth = _ids_in(scan_dir / DEPTH_DIR, ".png")
    pose = _ids_in(scan_dir / POSE_DIR, ".txt")
    complete = color & depth & pose
    incomplete = (color | depth | pose) - complete
    if incomplete:
        log.warning(
            "%s: %d frames lack one of colour/depth/pose and are left out (e.g. frame %d)",
            scan_dir,
            len(incomplete),
            min(incomplete),
        )
    return sorted(complete)


def has_export(scan_dir: str | Path) -> bool:
    """True if the folder holds a SensReader export (depth/ and pose/ folders)."""
    scan_dir = Path(scan_dir)
    return (scan_dir / DEPTH_DIR).is_dir() and (scan_dir / POSE_DIR).is_dir()


def _require(path: Path) -> Path:
    if not path.is_file():
        raise FileNotFoundError(f"export file not found: {path}")
    return path


def read_color(scan_dir: str | Path, index: int) -> np.ndarray:
    """Colour of frame `index`, uint8 (H, W, 3) RGB."""
    path = _require(frame_path(scan_dir, COLOR_DIR, index))
    try:
        with Image.open(path) as img:
            img.load()
            return np.asarray(img if img.mode == "RGB" else img.convert("RGB"))
    except IMAGE_ERRORS as e:
        raise FormatError(path, "image", "a decodable JPEG", str(e)) from e


def colour_file_bytes(data: bytes, source: Path, where: str) -> tuple[bytes, str]:
    """Encoded colour (a JPEG, a PNG, anything Pillow reads) as the bytes of an image file and its
    suffix: `data` unchanged when it is a JPEG (no re-encoding loss), else its pixels as a lossless
    PNG. The image is decoded first, so what is returned is known to read back; a FormatError
    naming `source` and `where` otherwise."""
    try:
        with Image.open(io.BytesIO(data)) as img:
            img.load()
            is_jpeg = img.format == "JPEG"
            rgb = np.asarray(img if img.mode == "RGB" else img.convert("RGB"))
    except IMAGE_ERRORS as e:
        raise FormatError(source, where, "a decodable colour image", str(e)) from e
    return (data, ".jpg") if is_jpeg else png_file_bytes(rgb)


def png_file_bytes(rgb: np.ndarray) -> tuple[bytes, str]:
    """Decoded uint8 (H, W, 3) colour as a lossless PNG file's bytes and its suffix."""
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(rgb, np.uint8)).save(buf, format="PNG")
    return buf.getvalue(), ".png"


def read_depth_mm(scan_dir: str | Path, index: int) -> np.ndarray:
    """Depth of frame `index`, uint16 (H, W) millimetres (0 = missing)."""
    path = _require(frame_path(scan_dir, DEPTH_DIR, index))
    try:
        with Image.open(path) as img:
            img.load()
            mode = img.mode
            depth = np.asarray(img)
    except IMAGE_ERRORS as e:
        raise FormatError(path, "image", "a decodable 16-bit PNG", str(e)) from e
    if mode not in _DEPTH_MODES or depth.ndim != 2:
        raise FormatError(path, "image mode", "16-bit greyscale (uint16 millimetres)", mode)
    if mode == "I" and depth.size and (depth.min() < 0 or depth.max() > 65535):
        raise FormatError(
            path, "depth values", "0..65535 millimetres", f"{depth.min()}..{depth.max()}"
        )
    return depth.astype(np.uint16)


def read_pose(scan_dir: str | Path, index: int) -> np.ndarray:
    """Camera-to-world pose of frame `index`, 4 × 4 float64, non-finite values kept as they are
    (check validity with `cgisnet.geometry.is_valid_pose`)."""
    return read_matrix_txt(_require(frame_path(scan_dir, POSE_DIR, index)))


def image_size(path: Path) -> tuple[int, int]:
    try:
        with Image.open(path) as img:
            return img.size
    except IMAGE_ERRORS as e:
        raise FormatError(path, "image", "a readable image", str(e)) from e


def _intrinsics(path: Path, width: int, height: int) -> Intrinsics:
    try:
        return Intrinsics.from_matrix(read_matrix_txt(path), width, height)
    except ValueError as e:
        if isinstance(e, FormatError):
            raise
        raise FormatError(path, "intrinsic matrix", "finite positive focal lengths", str(e)) from e


def read_intrinsics(scan_dir: str | Path) -> tuple[Intrinsics, Intrinsics]:
    """(colour, depth) cameras from `intrinsic/*.txt`, image sizes from the info file when present,
    else from the first exported images; without `intrinsic/`, the info file's cameras."""
    scan_dir = Path(scan_dir)
    info_path = scan_dir / f"{scan_dir.name}.txt"
    kc, kd = (
        scan_dir / INTRINSIC_DIR / "intrinsic_color.txt",
        scan_dir / INTRINSIC_DIR / "intrinsic_depth.txt",
    )
    info = read_info(info_path) if info_path.is_file() else None
    if not (kc.is_file() and kd.is_file()):
        if info is None:
            raise FileNotFoundError(
                f"{scan_dir}: neither intrinsic/intrinsic_*.txt nor {info_path.name}"
            )
        return info.color_intrinsics, info.depth_intrinsics
    if info is not None:
        sizes = (info.color_width, info.color_height), (info.depth_width, info.depth_height)
    else:
        ids = export_frame_ids(scan_dir)
        if not ids:
            raise FileNotFoundError(
                f"{scan_dir}: no info file and no exported frames to size images"
            )
        sizes = (
            image_size(frame_path(scan_dir, COLOR_DIR, ids[0])),
            image_size(frame_path(scan_dir, DEPTH_DIR, ids[0])),
        )
    return _intrinsics(kc, *sizes[0]), _intrinsics(kd, *sizes[1])
