"""Writing `.sens` files, and exporting one to the SensReader layout (color/ depth/ pose/ intrinsic/)."""

from __future__ import annotations

import io
import logging
import zlib
from collections.abc import Iterable
from pathlib import Path

import numpy as np
from PIL import Image
from tqdm import tqdm

from cgisnet.geometry import Intrinsics
from cgisnet.io.atomic import atomic_open
from cgisnet.io.errors import FormatError
from cgisnet.scannet.export import write_frame, write_matrix_txt
from cgisnet.scannet.info import ScanInfo, write_info
from cgisnet.scannet.sens_format import (
    COLOR_JPEG,
    DEPTH_ZLIB_USHORT,
    FRAME_HEADER_STRUCT,
    U64,
    SensHeader,
    pack_header,
)
from cgisnet.scannet.sens_frame import SensFrame, depth_to_mm
from cgisnet.scannet.sens_reader import SensReader

log = logging.getLogger(__name__)

FPS = 30.0
"""Frame rate used for the timestamps of frames written from arrays (ScanNet streams at 30 fps)."""


def timestamp_us(index: int) -> int:
    """Timestamp in microseconds of frame `index` at 30 fps."""
    return round(index * 1_000_000 / FPS)


def _encode(header: SensHeader, k: int, item, jpeg_quality: int) -> tuple:
    """(pose, colour ts, depth ts, colour bytes, depth bytes) of one frame to write."""
    if isinstance(item, SensFrame):  # copied as it is (same encodings as `header` assumed)
        return (
            item.pose,
            item.color_timestamp,
            item.depth_timestamp,
            item.color_bytes,
            item.depth_bytes,
        )
    pose, color, depth = item
    if (header.color_compression, header.depth_compression) != (COLOR_JPEG, DEPTH_ZLIB_USHORT):
        raise ValueError(
            "frames given as arrays are written as JPEG + zlib; the header must say so"
        )
    pose = np.asarray(pose, dtype=np.float64)
    color, depth = np.asarray(color), np.asarray(depth)
    if pose.shape != (4, 4):
        raise ValueError(f"frame {k}: pose must be 4x4, got {pose.shape}")
    if color.dtype != np.uint8 or color.shape != (header.color_height, header.color_width, 3):
        raise ValueError(
            f"frame {k}: colour must be uint8 {(header.color_height, header.color_width, 3)},"
            f" got {color.dtype} {color.shape}"
        )
    if depth.dtype != np.uint16 or depth.shape != (header.depth_height, header.depth_width):
        raise ValueError(
            f"frame {k}: depth must be uint16 {(header.depth_height, header.depth_width)},"
            f" got {depth.dtype} {depth.shape}"
        )
    buf = io.BytesIO()
    Image.fromarray(color).save(buf, format="JPEG", quality=jpeg_quality)
    depth_bytes = zlib.compress(depth.astype("<u2").tobytes())
    ts = timestamp_us(k)
    return pose, ts, ts, buf.getvalue(), depth_bytes


def write_sens(
    path: str | Path,
    header: SensHeader,
    frames: Iterable[tuple[np.ndarray, np.ndarray, np.ndarray] | SensFrame],
    jpeg_quality: int = 90,
) -> int:
    """Write a `.sens` file from `(pose, colour uint8 (H,W,3), depth uint16 (H,W))` tuples (or
    `SensFrame`s, whose encoded bytes and timestamps are copied). Streams: one frame in memory at a
    time. The header's frame count is replaced by the number written, which is returned. Ends with
    an empty IMU block."""
    path = Path(path)
    count = 0
    with atomic_open(path, "wb") as f:
        f.write(pack_header(header, 0))
        count_at = f.tell() - U64.size  # the frame count is the header's last field
        for k, item in enumerate(frames):
            pose, ts_color, ts_depth, color_bytes, depth_bytes = _encode(
                header, k, item, jpeg_quality
            )
            pose32 = np.asarray(pose, np.float32).reshape(16)
            f.write(
                FRAME_HEADER_STRUCT.pack(
                    *pose32, ts_color, ts_depth, len(color_bytes), len(depth_bytes)
                )
            )
            f.write(color_bytes)
            f.write(depth_bytes)
            count += 1
        f.write(U64.pack(0))  # IMU block: no measurements
        f.seek(count_at)
        f.write(U64.pack(count))
    return count


def info_from_header(header: SensHeader, num_frames: int, source: Path | None = None) -> ScanInfo:
    """A scan info record for a `.sens` whose folder has no `<scan>.txt` (`source` names the file
    in errors)."""
    try:
        color = Intrinsics.from_matrix(
            header.intrinsic_color, header.color_width, header.color_height
        )
        depth = Intrinsics.from_matrix(
            header.intrinsic_depth, header.depth_width, header.depth_height
        )
    except ValueError as e:
        raise FormatError(
            source or "<sens header>", "header intrinsics", "finite positive focal lengths", str(e)
        ) from e
    # The extrinsics map each camera into the sensor frame, so colour → depth = E_d⁻¹ · E_c.
    extrinsic_depth = np.asarray(header.extrinsic_depth, np.float64)
    extrinsic_color = np.asarray(header.extrinsic_color, np.float64)
    try:
        color_to_depth = np.linalg.inv(extrinsic_depth) @ extrinsic_color
    except np.linalg.LinAlgError:
        color_to_depth = np.eye(4)
    return ScanInfo(
        color_width=header.color_width,
        color_height=header.color_height,
        depth_width=header.depth_width,
        depth_height=header.depth_height,
        color_intrinsics=color,
        depth_intrinsics=depth,
        color_to_depth=color_to_depth,
        num_color_frames=num_frames,
        num_depth_frames=num_frames,
    )


def export_sens(sens_path: str | Path, scan_dir: str | Path, frame_step: int = 1) -> list[int]:
    """Export every `frame_step`-th frame of a `.sens` to `scan_dir` in the SensReader layout.

    Files are named by original frame index (gaps when `frame_step` > 1). JPEG colour is copied
    byte for byte (no re-encoding loss); depth is written in millimetres. Also writes
    `intrinsic/*.txt` and, if absent, `<scan>.txt`. A frame whose images do not decode is skipped
    with a warning and counted; a truncated or miscounted file raises FormatError before anything
    is written. Returns the exported ids.
    """
    if frame_step < 1:
        raise ValueError(f"frame_step must be >= 1, got {frame_step}")
    reader = SensReader(sens_path)
    reader.poses()  # walks every record header: a truncated or miscounted file fails before writing
    header = reader.header
    scan_dir = Path(scan_dir)
    folder = scan_dir / "intrinsic"
    write_matrix_txt(folder / "intrinsic_color.txt", header.intrinsic_color)
    write_matrix_txt(folder / "extrinsic_color.txt", header.extrinsic_color)
    write_matrix_txt(folder / "intrinsic_depth.txt", header.intrinsic_depth)
    write_matrix_txt(folder / "extrinsic_depth.txt", header.extrinsic_depth)
    info_path = scan_dir / f"{scan_dir.name}.txt"
    if not info_path.exists():
        write_info(info_path, info_from_header(header, len(reader), reader.path))
    exported, skipped = [], 0
    total = (len(reader) + frame_step - 1) // frame_step
    for frame in tqdm(
        reader.iter_frames(0, frame_step),
        total=total,
        desc=f"export {scan_dir.name}",
        unit="frame",
        disable=None,
    ):
        try:
            color = frame.color(header)  # decoded to check it; the JPEG itself is copied
            depth_mm = depth_to_mm(frame.depth(header), header.depth_shift)
        except FormatError as e:
            log.warning("skipping a frame: %s", e)
            skipped += 1
            continue
        color_out = frame.color_bytes if header.color_compression == COLOR_JPEG else color
        write_frame(scan_dir, frame.index, color_out, depth_mm, frame.pose)
        exported.append(frame.index)
    log.info(
        "%s: exported %d frames to %s (%d skipped: images did not decode)",
        reader.path.name,
        len(exported),
        scan_dir,
        skipped,
    )
    return exported
