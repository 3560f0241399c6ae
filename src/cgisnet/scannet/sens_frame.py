"""One frame record of a `.sens` file and its decoding (colour: JPEG / PNG / raw; depth: zlib or
raw uint16, in millimetres), each failure a `FormatError` naming the file and the frame."""

from __future__ import annotations

import io
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

from cgisnet.io.errors import FormatError
from cgisnet.io.images import IMAGE_ERRORS
from cgisnet.scannet.sens_format import (
    COLOR_COMPRESSION,
    COLOR_JPEG,
    DEPTH_COMPRESSION,
    DEPTH_ZLIB_USHORT,
    SensHeader,
)


def depth_to_mm(depth: np.ndarray, depth_shift: float) -> np.ndarray:
    """Stored depth values → uint16 millimetres (identity for ScanNet's shift of 1000)."""
    if depth_shift == 1000.0:
        return depth
    mm = np.rint(depth.astype(np.float64) * (1000.0 / depth_shift))
    return np.clip(mm, 0, 65535).astype(np.uint16)


@dataclass
class SensFrame:
    """One frame record of a `.sens` file, images still encoded."""

    index: int
    """Frame number in the file (0-based)."""
    pose: np.ndarray
    """Camera-to-world, 4 × 4 float64 (-inf where tracking was lost)."""
    color_timestamp: int
    """Colour timestamp (microseconds in ScanNet)."""
    depth_timestamp: int
    """Depth timestamp."""
    color_bytes: bytes
    """Encoded colour image (a JPEG for ScanNet)."""
    depth_bytes: bytes
    """Encoded depth (zlib-compressed uint16 for ScanNet)."""
    source: Path | None = None
    """The `.sens` file this came from (named in decoding errors)."""

    def _where(self, what: str) -> tuple[Path, str]:
        return (self.source or Path("<sens frame>"), f"frame {self.index} {what}")

    def color(self, header: SensHeader | None = None) -> np.ndarray:
        """Decoded colour, uint8 (H, W, 3) RGB. With `header`, its encoding and size are checked."""
        compression = COLOR_JPEG if header is None else header.color_compression
        if compression == 0:
            if header is None:
                raise ValueError("raw colour needs the header for its size")
            shape = (header.color_height, header.color_width, 3)
            if len(self.color_bytes) != int(np.prod(shape)):
                raise FormatError(
                    *self._where("colour"),
                    f"{np.prod(shape)} raw RGB bytes",
                    str(len(self.color_bytes)),
                )
            return np.frombuffer(self.color_bytes, np.uint8).reshape(shape).copy()
        if compression not in (1, 2):
            raise FormatError(
                *self._where("colour"),
                "JPEG, PNG or raw colour",
                COLOR_COMPRESSION.get(compression, str(compression)),
            )
        try:
            with Image.open(io.BytesIO(self.color_bytes)) as img:
                img.load()
                rgb = np.asarray(img if img.mode == "RGB" else img.convert("RGB"))
        except IMAGE_ERRORS as e:
            raise FormatError(*self._where("colour"), "a decodable JPEG/PNG image", str(e)) from e
        if header is not None and rgb.shape[:2] != (header.color_height, header.color_width):
            raise FormatError(
                *self._where("colour"),
                f"{header.color_width}x{header.color_height} pixels",
                f"{rgb.shape[1]}x{rgb.shape[0]}",
            )
        return rgb

    def depth(self, header: SensHeader) -> np.ndarray:
        """Decoded depth as stored, uint16 (H, W) (millimetres when depth_shift is 1000)."""
        if header.depth_compression == DEPTH_ZLIB_USHORT:
            try:
                raw = zlib.decompress(self.depth_bytes)
            except zlib.error as e:
                raise FormatError(*self._where("depth"), "zlib-compressed uint16", str(e)) from e
        elif header.depth_compression == 0:
            raw = self.depth_bytes
        else:
            raise FormatError(
                *self._where("depth"),
                "zlib or raw uint16 depth",
                DEPTH_COMPRESSION.get(header.depth_compression),
            )
        expected = header.depth_width * header.depth_height * 2
        if len(raw) != expected:
            raise FormatError(
                *self._where("depth"),
                f"{expected} bytes ({header.depth_width}x{header.depth_height} uint16)",
                f"{len(raw)} bytes",
            )
        depth = np.frombuffer(raw, "<u2").reshape(header.depth_height, header.depth_width)
        return depth.astype(np.uint16)  # native byte order, writable copy
