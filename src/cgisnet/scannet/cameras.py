"""The cameras of a scan: the declared intrinsics (info file, `intrinsic/*.txt` or the `.sens`
header) at the size of the images the scan actually stores.

A SensReader export may hold resized images (its `image_size` option); the camera is then scaled
to them. A resize keeps the aspect ratio up to rounding (ScanNet's 1296 × 968 colour resized to
640 × 480 changes it by 0.4 %). An image whose aspect ratio differs by more is not a resize:
scaling the camera to it would stretch it unevenly, so such an image never sizes the camera, and
the frame holding it is refused on its own (`check_image_size`, a FormatError naming the image).
"""

from __future__ import annotations

import logging
from collections import Counter
from pathlib import Path

import numpy as np

from cgisnet.geometry import Intrinsics
from cgisnet.io.errors import FormatError
from cgisnet.scannet import export
from cgisnet.scannet.info import ScanInfo
from cgisnet.scannet.sens_format import SensHeader

log = logging.getLogger(__name__)

ASPECT_TOLERANCE = 0.01
"""Largest relative change of the aspect ratio still taken for a resize of the declared camera."""


def fit_camera(camera: Intrinsics, width: int, height: int) -> Intrinsics | None:
    """`camera` at `width` × `height` if that size is the camera's own or a resize of it, else
    None (another aspect ratio)."""
    if (width, height) == (camera.width, camera.height):
        return camera
    sx, sy = width / camera.width, height / camera.height
    if abs(sx / sy - 1.0) > ASPECT_TOLERANCE:
        return None
    return camera.scaled(width, height)


def export_camera(scan_dir: Path, kind: str, declared: Intrinsics, ids: list[int]) -> Intrinsics:
    """The camera of an export's `kind` images ("color" or "depth"): `declared`, scaled to the size
    most of the first, middle and last frames' images share when that is a resize of it (so one
    odd or unreadable image neither stretches the camera nor decides it for every frame)."""
    sizes = Counter()
    for i in dict.fromkeys((ids[0], ids[len(ids) // 2], ids[-1])):
        try:
            size = export.image_size(export.frame_path(scan_dir, kind, i))
        except FormatError:
            continue  # that frame is refused when it is read
        if fit_camera(declared, *size) is not None:
            sizes[size] += 1
    if not sizes:
        return declared
    (width, height), _ = sizes.most_common(1)[0]
    if (width, height) != (declared.width, declared.height):
        log.info(
            "%s: %s images are %dx%d, camera %dx%d: scaling",
            scan_dir.name,
            kind,
            width,
            height,
            declared.width,
            declared.height,
        )
    return fit_camera(declared, width, height)


def sens_cameras(
    info: ScanInfo, header: SensHeader, info_path: Path
) -> tuple[Intrinsics, Intrinsics]:
    """The info file's (colour, depth) cameras at the image sizes of the `.sens` header; a
    FormatError naming the info file when a size is not the camera's own or a resize of it (every
    frame would be off)."""
    return (
        _sens_camera(
            info.color_intrinsics, header.color_width, header.color_height, info_path, "color"
        ),
        _sens_camera(
            info.depth_intrinsics, header.depth_width, header.depth_height, info_path, "depth"
        ),
    )


def _sens_camera(
    declared: Intrinsics, width: int, height: int, info_path: Path, what: str
) -> Intrinsics:
    camera = fit_camera(declared, width, height)
    if camera is None:
        raise FormatError(
            info_path,
            f"{what}Width/{what}Height",
            f"{width}x{height} (the {what} images of the .sens) or a resize of it",
            f"{declared.width}x{declared.height}",
        )
    return camera


def check_image_size(image: np.ndarray, camera: Intrinsics, path: Path, field: str) -> None:
    """An image must have its camera's size: a FormatError naming the image's file otherwise."""
    height, width = image.shape[:2]
    if (width, height) != (camera.width, camera.height):
        raise FormatError(
            path,
            field,
            f"{camera.width}x{camera.height} pixels (the camera's)",
            f"{width}x{height}",
        )
