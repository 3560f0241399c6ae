"""Keyframe cloud PLY: binary little-endian, x y z float32, red green blue uint8, label int32.

The writer emits standard PLY type names (`float`, `uchar`, `int`) so any viewer opens the file,
and records the camera-frame centroid that was subtracted as a header comment
(`comment centroid_camera <x> <y> <z>`), so the un-meaned cloud is recoverable from the file alone.
The reader also accepts the authors' release files (numpy type names, label property `class`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import plyfile

from cgisnet.atomic import atomic_write_bytes
from cgisnet.errors import FormatError

CLOUD_DTYPE = np.dtype(
    [
        ("x", "<f4"),
        ("y", "<f4"),
        ("z", "<f4"),
        ("red", "u1"),
        ("green", "u1"),
        ("blue", "u1"),
        ("label", "<i4"),
    ]
)
_PLY_TYPES = {"<f4": "float", "|u1": "uchar", "<i4": "int"}
_LABEL_NAMES = ("label", "class")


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


def cloud_ply_bytes(
    xyz: np.ndarray, rgb: np.ndarray, label: np.ndarray, centroid_camera: np.ndarray | None
) -> bytes:
    """The exact bytes of a cloud PLY (deterministic: same arrays, same bytes)."""
    n = len(xyz)
    if np.shape(xyz) != (n, 3) or np.shape(rgb) != (n, 3) or np.shape(label) != (n,):
        raise ValueError(
            f"cloud arrays disagree: xyz {np.shape(xyz)}, rgb {np.shape(rgb)}, label {np.shape(label)}"
        )
    data = np.empty(n, CLOUD_DTYPE)
    data["x"], data["y"], data["z"] = (np.asarray(xyz, np.float32)[:, k] for k in range(3))
    data["red"], data["green"], data["blue"] = (np.asarray(rgb, np.uint8)[:, k] for k in range(3))
    data["label"] = np.asarray(label, np.int32)
    lines = ["ply", "format binary_little_endian 1.0"]
    lines.append(
        "comment cgisnet keyframe cloud: camera frame (x right, y down, z forward), metres"
    )
    if centroid_camera is not None:
        c = [float(v) for v in centroid_camera]
        lines.append(f"comment centroid_camera {c[0]!r} {c[1]!r} {c[2]!r}")
    lines.append(f"element vertex {n}")
    for name in CLOUD_DTYPE.names:
        lines.append(f"property {_PLY_TYPES[CLOUD_DTYPE[name].str]} {name}")
    lines.append("end_header")
    return ("\n".join(lines) + "\n").encode("ascii") + data.tobytes()


def write_cloud_ply(
    path: str | Path,
    xyz: np.ndarray,
    rgb: np.ndarray,
    label: np.ndarray,
    centroid_camera: np.ndarray | None = None,
) -> None:
    """Write a cloud PLY atomically (temp file in the same folder, then os.replace)."""
    atomic_write_bytes(Path(path), cloud_ply_bytes(xyz, rgb, label, centroid_camera))


def read_cloud_ply(path: str | Path) -> Cloud:
    """Read a cloud PLY written by `write_cloud_ply` or by the authors' generator."""
    path = Path(path)
    try:
        ply = plyfile.PlyData.read(str(path))
    except FileNotFoundError:
        raise
    except Exception as exc:  # plyfile raises several types for a malformed file
        raise FormatError(path, "header", "a PLY file", f"{type(exc).__name__}: {exc}") from exc
    if "vertex" not in ply:
        raise FormatError(path, "element vertex", "a vertex element")
    vertex = ply["vertex"].data
    names = vertex.dtype.names or ()
    for field in ("x", "y", "z", "red", "green", "blue"):
        if field not in names:
            raise FormatError(path, f"vertex property {field}", "present", f"properties {names}")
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
