"""What every layout reader produces: a posed RGB-D sequence described by file paths.

Nothing is decoded here; the importer loads each frame's images when it gets to it, so a reader
costs a directory listing and the pose files.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cgisnet.geometry import Intrinsics
from cgisnet.io.errors import FormatError


@dataclass(frozen=True)
class SourceFrame:
    """One frame of the source sequence, in sequence order."""

    name: str
    """The frame's identity in the source (e.g. `00003`, `seq-01/frame-000000`, a TUM timestamp)."""
    color_path: Path | None
    """Colour image file; None when the layout has no colour for this frame."""
    depth_path: Path | None
    """Depth image file; None when the layout has no depth for this frame."""
    pose: np.ndarray | None
    """4 × 4 camera-to-world pose as read (validity is checked later); None when unreadable."""
    pose_source: str
    """Where the pose came from, for the record (a file, or a file and line)."""
    problem: tuple[str, str] | None = None
    """(kind, detail) when the reader already knows the frame cannot be imported."""
    timestamp_s: float | None = None
    """Capture time in seconds, where the layout has one."""


@dataclass(frozen=True)
class CameraSpec:
    """A pinhole matrix and the image size it was given for (None = whatever the images are)."""

    k: np.ndarray
    """3 × 3 intrinsic matrix."""
    size: tuple[int, int] | None
    """(width, height) the matrix belongs to; it is rescaled for images of another size."""
    origin: str
    """Where the numbers came from (a file, a layout default, the command line)."""
    is_default: bool = False
    """True for a layout's default camera (the user should give their own)."""

    def resolve(self, width: int, height: int) -> Intrinsics:
        """The intrinsics for an image of `width` × `height`."""
        if self.size is None or self.size == (width, height):
            return Intrinsics.from_matrix(self.k, width, height)
        return Intrinsics.from_matrix(self.k, *self.size).scaled(width, height)


@dataclass(frozen=True)
class RGBDSequence:
    """A posed RGB-D sequence found on disk."""

    layout: str
    """Layout name (`scannet`, `7scenes`, `tum`, `images-depth-poses`)."""
    root: Path
    """The folder that was read."""
    frames: tuple[SourceFrame, ...]
    """Frames in sequence order."""
    depth_camera: CameraSpec
    """Intrinsics of the depth images."""
    color_camera: CameraSpec | None = None
    """Intrinsics of the colour images; None = the depth camera's matrix, rescaled if sizes differ."""
    depth_units_per_m: float = 1000.0
    """Raw depth units per metre (1000 = millimetres, TUM uses 5000)."""
    depth_invalid_values: tuple[int, ...] = ()
    """Raw depth values that mean "no depth" besides 0 (7-Scenes uses 65535)."""
    color_to_depth: np.ndarray = field(default_factory=lambda: np.eye(4))
    """4 × 4 transform from the colour camera's frame to the depth camera's frame."""


_NUMBER = re.compile(r"[,\s]+")


def parse_numbers(text: str) -> list[float]:
    """Numbers separated by whitespace or commas (raises ValueError on anything else)."""
    return [float(tok) for tok in _NUMBER.split(text.strip()) if tok]


def read_matrix_file(path: Path, field_name: str = "matrix") -> np.ndarray:
    """A 3 × 3 or 4 × 4 matrix written as 9 or 16 numbers (row-major, any line breaks)."""
    try:
        values = parse_numbers(path.read_text())
    except ValueError as exc:
        raise FormatError(path, field_name, "9 or 16 numbers", found=str(exc)) from exc
    except OSError as exc:
        raise FormatError(path, field_name, "a readable text file", found=str(exc)) from exc
    if len(values) not in (9, 16):
        raise FormatError(
            path, field_name, "9 or 16 numbers (a 3x3 or 4x4 matrix)", f"{len(values)}"
        )
    n = 3 if len(values) == 9 else 4
    return np.asarray(values, dtype=np.float64).reshape(n, n)


def read_pose_file(path: Path) -> tuple[np.ndarray | None, tuple[str, str] | None]:
    """A 4 × 4 pose text file → (pose, None), or (None, (kind, detail)) when it cannot be read."""
    if not path.is_file():
        return None, ("missing pose", f"{path} does not exist")
    try:
        values = parse_numbers(path.read_text())
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        return None, ("unreadable pose", f"{path}: {exc}")
    if len(values) != 16:
        return None, ("unreadable pose", f"{path}: expected 16 numbers, found {len(values)}")
    return np.asarray(values, dtype=np.float64).reshape(4, 4), None


def intrinsics_matrix(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """3 × 3 K from the four pinhole numbers."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
