"""Reading the colour and depth images of foreign RGB-D layouts (JPEG/PNG colour, 16-bit PNG depth).

Every failure becomes a `FrameProblem` with a short reason, so the importer can skip the frame and
count it instead of stopping the whole import.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
from PIL import Image

JPEG_MAGIC = b"\xff\xd8\xff"


class FrameProblem(Exception):
    """One frame cannot be imported; `kind` is a short category counted in the summary."""

    def __init__(self, kind: str, detail: str) -> None:
        self.kind = kind
        self.detail = detail
        super().__init__(f"{kind}: {detail}")


def _open(path: Path, what: str) -> Image.Image:
    try:
        return Image.open(path)
    except FileNotFoundError as exc:
        raise FrameProblem(f"missing {what}", f"{path} does not exist") from exc
    except (OSError, ValueError, SyntaxError) as exc:
        raise FrameProblem(f"unreadable {what}", f"{path}: {exc}") from exc


def image_size(path: Path, what: str) -> tuple[int, int]:
    """(width, height) from the image header only (nothing decoded)."""
    with _open(path, what) as img:
        return int(img.width), int(img.height)


def is_jpeg(path: Path) -> bool:
    """True if the file starts with the JPEG magic bytes (whatever its extension says)."""
    try:
        with open(path, "rb") as f:
            return f.read(3) == JPEG_MAGIC
    except OSError:
        return False


def read_color(path: Path) -> np.ndarray:
    """Colour image as uint8 (H, W, 3) RGB."""
    with _open(path, "color") as img:
        try:
            # A truncated file decodes partially with only a warning; treat that as unreadable.
            with warnings.catch_warnings():
                warnings.simplefilter("error")
                rgb = np.asarray(img.convert("RGB"), dtype=np.uint8)
        except (OSError, ValueError, SyntaxError, Warning) as exc:
            raise FrameProblem("unreadable color", f"{path}: {exc}") from exc
    return rgb


def read_depth_raw(path: Path) -> np.ndarray:
    """Single-channel 16-bit depth image as uint16 (H, W), in the layout's own units."""
    with _open(path, "depth") as img:
        if img.mode not in ("I;16", "I;16B", "I;16L", "I"):
            raise FrameProblem(
                "unreadable depth",
                f"{path}: expected a 16-bit single-channel PNG, found {img.mode}",
            )
        try:
            raw = np.asarray(img)
        except (OSError, ValueError, SyntaxError) as exc:
            raise FrameProblem("unreadable depth", f"{path}: {exc}") from exc
    if raw.dtype != np.uint16:
        # Some Pillow versions give 16-bit PNGs as 32-bit "I"; the values must still fit uint16.
        if raw.size and (raw.min() < 0 or raw.max() > 65535):
            raise FrameProblem("unreadable depth", f"{path}: values outside the uint16 range")
        raw = raw.astype(np.uint16)
    return raw


def depth_to_mm(
    raw: np.ndarray, units_per_m: float, invalid_values: tuple[int, ...] = ()
) -> np.ndarray:
    """Convert raw depth (units_per_m per metre, listed values = no depth) to uint16 millimetres."""
    invalid = np.isin(raw, np.asarray(invalid_values, dtype=raw.dtype)) if invalid_values else None
    if units_per_m == 1000.0:
        mm = raw.copy()
    else:
        scaled = np.rint(raw.astype(np.float64) * (1000.0 / units_per_m))
        mm = np.clip(scaled, 0, 65535).astype(np.uint16)
    if invalid is not None:
        mm[invalid] = 0
    return mm
