"""The keyframe cloud: the one point-cloud type of the project, and its PLY file.

File: binary little-endian, x y z float32, red green blue uint8, label int32, with the camera-frame
centroid that was subtracted recorded as a header comment (`comment centroid_camera <x> <y> <z>`),
so the un-meaned cloud is recoverable from the file alone. The reader also accepts the authors'
release files (numpy type names, label property `class`) and clouds without labels; it refuses a
point with a NaN or infinite coordinate (FormatError naming the file, row and property).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cgisnet.io.errors import FormatError
from cgisnet.io.ply import XYZ_RGB_FIELDS, ply_bytes, read_ply, vertex_table, write_ply

CLOUD_DTYPE = np.dtype([*XYZ_RGB_FIELDS, ("label", "<i4")])
_LABEL_NAMES = ("label", "class")
_HEADER_COMMENT = "cgisnet keyframe cloud: camera frame (x right, y down, z forward), metres"


@dataclass
class Cloud:
    """One keyframe cloud as stored: camera-frame, zero-meaned coordinates."""

    xyz: np.ndarray
    """(N, 3) float32 metres, camera frame (x right, y down, z forward), zero-meaned."""
    rgb: np.ndarray
    """(N, 3) uint8."""
    label: np.ndarray
    """(N,) int32 NYU40 id in the ScanNet-20 set, 0 = ignored / unlabelled."""
    centroid_camera: np.ndarray | None = None
    """(3,) float64 camera-frame centroid that was subtracted, if the file records it."""


def cloud_vertices(xyz: np.ndarray, rgb: np.ndarray, label: np.ndarray) -> np.ndarray:
    """The structured vertex array of a cloud file."""
    n = len(xyz)
    if np.shape(xyz) != (n, 3) or np.shape(rgb) != (n, 3) or np.shape(label) != (n,):
        raise ValueError(
            f"cloud arrays disagree: xyz {np.shape(xyz)}, rgb {np.shape(rgb)}, label {np.shape(label)}"
        )
    data = np.empty(n, CLOUD_DTYPE)
    data["x"], data["y"], data["z"] = (np.asarray(xyz, np.float32)[:, k] for k in range(3))
    data["red"], data["green"], data["blue"] = (np.asarray(rgb, np.uint8)[:, k] for k in range(3))
    data["label"] = np.asarray(label, np.int32)
    return data


def _comments(centroid_camera: np.ndarray | None) -> list[str]:
    comments = [_HEADER_COMMENT]
    if centroid_camera is not None:
        c = [float(v) for v in centroid_camera]
        comments.append(f"centroid_camera {c[0]!r} {c[1]!r} {c[2]!r}")
    return comments


def cloud_ply_bytes(
    xyz: np.ndarray, rgb: np.ndarray, label: np.ndarray, centroid_camera: np.ndarray | None
) -> bytes:
    """The exact bytes of a cloud PLY (deterministic: same arrays, same bytes)."""
    return ply_bytes(cloud_vertices(xyz, rgb, label), None, _comments(centroid_camera))


def write_cloud_ply(
    path: str | Path,
    xyz: np.ndarray,
    rgb: np.ndarray,
    label: np.ndarray,
    centroid_camera: np.ndarray | None = None,
) -> None:
    """Write a cloud PLY atomically (temp file in the same folder, then os.replace)."""
    write_ply(path, cloud_vertices(xyz, rgb, label), None, _comments(centroid_camera))


def read_cloud_ply(path: str | Path) -> Cloud:
    """Read a cloud PLY written by `write_cloud_ply` or by the authors' generator."""
    path = Path(path)
    ply = read_ply(path)
    # A NaN or infinite point is refused here, naming the file: downstream (a query, a batch) it
    # would fail far from it.
    required = ("x", "y", "z", "red", "green", "blue")
    vertex = vertex_table(path, ply, required, finite=("x", "y", "z"))
    names = vertex.dtype.names or ()
    xyz = np.stack([vertex[k] for k in ("x", "y", "z")], axis=1).astype(np.float32)
    rgb = np.stack([vertex[k] for k in ("red", "green", "blue")], axis=1).astype(np.uint8)
    label_name = next((k for k in _LABEL_NAMES if k in names), None)
    label = (
        np.zeros(len(xyz), np.int32)
        if label_name is None
        else np.asarray(vertex[label_name]).astype(np.int32)
    )
    centroid = None
    for comment in ply.comments:
        parts = comment.split()
        if len(parts) == 4 and parts[0] == "centroid_camera":
            try:
                centroid = np.array([float(v) for v in parts[1:]], np.float64)
            except ValueError as exc:
                raise FormatError(
                    path, "comment centroid_camera", "three numbers", comment
                ) from exc
    return Cloud(xyz=xyz, rgb=rgb, label=label, centroid_camera=centroid)
