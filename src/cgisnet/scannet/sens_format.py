"""The `.sens` byte layout (version 4, little-endian; docs/paper.md Appendix): its header (frames:
`sens_frame`).

uint32 version (4) | uint64 n + n bytes sensor name
float32[16] × 4: colour intrinsics, colour extrinsics, depth intrinsics, depth extrinsics
int32 colour compression (2 = JPEG) | int32 depth compression (1 = zlib uint16)
uint32 colour width, colour height, depth width, depth height | float32 depth shift | uint64 frames
per frame: float32[16] camera-to-world | uint64 colour ts, depth ts, colour bytes, depth bytes
           | colour bytes | depth bytes
IMU block: uint64 count + 128-byte records (not read here; a file may end right after the last frame)

The header's frame count is checked against the file size (a corrupt count fails at once), and
whatever follows the last declared frame must be the IMU block or nothing (`is_valid_tail`), so a
count smaller than the frames present is found instead of dropping the rest.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cgisnet.geometry import Intrinsics
from cgisnet.io.errors import FormatError

SENS_VERSION = 4
COLOR_COMPRESSION = {-1: "unknown", 0: "raw", 1: "png", 2: "jpeg"}
DEPTH_COMPRESSION = {-1: "unknown", 0: "raw_ushort", 1: "zlib_ushort", 2: "occi_ushort"}
COLOR_PNG = 1
COLOR_JPEG = 2
DEPTH_ZLIB_USHORT = 1

VERSION_STRUCT = struct.Struct("<I")
U64 = struct.Struct("<Q")
MATRICES_STRUCT = struct.Struct("<64f")
HEADER_TAIL_STRUCT = struct.Struct("<ii4IfQ")  # compressions, 4 sizes, depth shift, frame count
FRAME_HEADER_STRUCT = struct.Struct("<16f4Q")  # pose, colour ts, depth ts, colour size, depth size
IMU_RECORD_BYTES = 128  # 5 float64 vectors (rotation rate … gravity) + a uint64 timestamp


def _eye32() -> np.ndarray:
    return np.eye(4, dtype=np.float32)


@dataclass(frozen=True, eq=False)
class SensHeader:
    """The fixed header of a `.sens` file."""

    version: int = SENS_VERSION
    """Format version; only 4 exists."""
    sensor_name: str = ""
    """Free text naming the sensor (e.g. "StructureSensor")."""
    intrinsic_color: np.ndarray = field(default_factory=_eye32)
    """Colour intrinsics, 4 × 4 float32."""
    extrinsic_color: np.ndarray = field(default_factory=_eye32)
    """Colour extrinsics, 4 × 4 float32."""
    intrinsic_depth: np.ndarray = field(default_factory=_eye32)
    """Depth intrinsics, 4 × 4 float32."""
    extrinsic_depth: np.ndarray = field(default_factory=_eye32)
    """Depth extrinsics, 4 × 4 float32."""
    color_compression: int = COLOR_JPEG
    """Colour encoding: 0 raw RGB, 1 PNG, 2 JPEG."""
    depth_compression: int = DEPTH_ZLIB_USHORT
    """Depth encoding: 0 raw uint16, 1 zlib-compressed uint16 (2 = OCCI, unsupported)."""
    color_width: int = 0
    """Colour image width, pixels."""
    color_height: int = 0
    """Colour image height, pixels."""
    depth_width: int = 0
    """Depth image width, pixels."""
    depth_height: int = 0
    """Depth image height, pixels."""
    depth_shift: float = 1000.0
    """Stored depth value per metre (1000 = millimetres)."""
    num_frames: int = 0
    """Frame count from the header (a writer fills in the true count)."""

    @classmethod
    def from_intrinsics(
        cls,
        color: Intrinsics,
        depth: Intrinsics,
        sensor_name: str = "cgisnet",
        depth_shift: float = 1000.0,
        num_frames: int = 0,
    ) -> SensHeader:
        """A JPEG / zlib header for cameras `color` and `depth` (identity extrinsics)."""
        return cls(
            sensor_name=sensor_name,
            intrinsic_color=color.matrix4.astype(np.float32),
            intrinsic_depth=depth.matrix4.astype(np.float32),
            color_width=color.width,
            color_height=color.height,
            depth_width=depth.width,
            depth_height=depth.height,
            depth_shift=depth_shift,
            num_frames=num_frames,
        )

    @property
    def color_intrinsics(self) -> Intrinsics:
        """The colour camera as `Intrinsics`."""
        return Intrinsics.from_matrix(self.intrinsic_color, self.color_width, self.color_height)

    @property
    def depth_intrinsics(self) -> Intrinsics:
        """The depth camera as `Intrinsics`."""
        return Intrinsics.from_matrix(self.intrinsic_depth, self.depth_width, self.depth_height)


def pack_header(header: SensHeader, num_frames: int) -> bytes:
    """The header bytes, with `num_frames` as the frame count."""
    name = header.sensor_name.encode("utf-8")
    mats = [
        np.asarray(m, np.float32).reshape(16)
        for m in (
            header.intrinsic_color,
            header.extrinsic_color,
            header.intrinsic_depth,
            header.extrinsic_depth,
        )
    ]
    return b"".join(
        [
            VERSION_STRUCT.pack(header.version),
            U64.pack(len(name)),
            name,
            MATRICES_STRUCT.pack(*np.concatenate(mats)),
            HEADER_TAIL_STRUCT.pack(
                header.color_compression,
                header.depth_compression,
                header.color_width,
                header.color_height,
                header.depth_width,
                header.depth_height,
                header.depth_shift,
                num_frames,
            ),
        ]
    )


def _read_exact(f, n: int, path: Path, field_name: str) -> bytes:
    data = f.read(n)
    if len(data) != n:
        raise FormatError(path, field_name, f"{n} bytes", f"{len(data)} bytes (file truncated)")
    return data


def read_header(f, path: Path, file_size: int) -> SensHeader:
    """Parse the header from an open binary file positioned at byte 0."""
    (version,) = VERSION_STRUCT.unpack(_read_exact(f, 4, path, "header version"))
    if version != SENS_VERSION:
        raise FormatError(path, "header version", str(SENS_VERSION), str(version))
    (name_len,) = U64.unpack(_read_exact(f, 8, path, "header sensor name length"))
    if name_len > file_size:
        raise FormatError(
            path, "header sensor name length", "a length within the file", str(name_len)
        )
    name = _read_exact(f, name_len, path, "header sensor name").decode("utf-8", errors="replace")
    mats = np.array(
        MATRICES_STRUCT.unpack(_read_exact(f, 256, path, "header matrices")), np.float32
    )
    mats = mats.reshape(4, 4, 4)
    tail = HEADER_TAIL_STRUCT.unpack(_read_exact(f, HEADER_TAIL_STRUCT.size, path, "header sizes"))
    color_c, depth_c, cw, ch, dw, dh, shift, n = tail
    if color_c not in COLOR_COMPRESSION:
        raise FormatError(path, "header colour compression", "0, 1 or 2", str(color_c))
    if depth_c not in DEPTH_COMPRESSION:
        raise FormatError(path, "header depth compression", "0, 1 or 2", str(depth_c))
    if min(cw, ch, dw, dh) == 0:
        raise FormatError(path, "header image sizes", "positive sizes", f"{cw}x{ch}, {dw}x{dh}")
    if not (np.isfinite(shift) and shift > 0):
        raise FormatError(path, "header depth shift", "a positive number", str(shift))
    _check_frame_count(path, n, file_size - f.tell())
    return SensHeader(
        version,
        name,
        mats[0],
        mats[1],
        mats[2],
        mats[3],
        color_c,
        depth_c,
        cw,
        ch,
        dw,
        dh,
        float(shift),
        n,
    )


def _check_frame_count(path: Path, n: int, bytes_left: int) -> None:
    """Refuse a frame count the rest of the file cannot hold (each record takes at least its
    96-byte header), before anything is allocated for it."""
    most = bytes_left // FRAME_HEADER_STRUCT.size
    if n > most:
        raise FormatError(
            path,
            "num_frames",
            f"at most {most} frames ({bytes_left} bytes after the header,"
            f" {FRAME_HEADER_STRUCT.size} or more per frame)",
            f"{n} frames in the header",
        )


def is_valid_tail(f, start: int, file_size: int) -> bool:
    """Whether the bytes from `start` are what may follow the last frame: nothing, or the IMU
    block (a uint64 count and that many 128-byte records) and nothing after it."""
    rest = file_size - start
    if rest == 0:
        return True
    if rest < U64.size:
        return False
    f.seek(start)
    (count,) = U64.unpack(f.read(U64.size))
    return rest == U64.size + count * IMU_RECORD_BYTES
