"""Keyframe colour images as the image baselines read them: `read_rgb_image(path)` → (H, W, 3)
uint8 RGB, with a clear error naming the file when it is missing or does not decode."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from cgisnet.io.errors import FormatError, MissingInputError

IMAGE_ERRORS = (OSError, ValueError, SyntaxError, Image.DecompressionBombError)
"""What Pillow raises for an image it cannot or will not decode (a 300-Mpixel PNG of a few
hundred KB is a decompression bomb): the frame is skipped, the build goes on."""


def read_rgb_image(path: str | Path) -> np.ndarray:
    """The image at `path` as (H, W, 3) uint8 RGB (greyscale and palette images converted)."""
    path = Path(path)
    if not path.is_file():
        raise MissingInputError(f"image {path} does not exist")
    try:
        with Image.open(path) as img:
            img.load()
            rgb = img if img.mode == "RGB" else img.convert("RGB")
            out = np.asarray(rgb, dtype=np.uint8)
    except IMAGE_ERRORS as exc:
        raise FormatError(path, "image", "a decodable colour image (JPEG / PNG)", str(exc)) from exc
    if out.ndim != 3 or out.shape[2] != 3 or min(out.shape[:2]) < 1:
        raise FormatError(path, "image", "an (H, W, 3) RGB image", f"shape {out.shape}")
    return out
