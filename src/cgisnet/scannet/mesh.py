"""ScanNet meshes: `<scan>_vh_clean.ply`, `<scan>_vh_clean_2.ply` and `<scan>_vh_clean_2.labels.ply`.

Reading and writing go through the project's one PLY module (`cgisnet.io.ply`). The layout is
ScanNet's own: vertex `x y z` (float) `red green blue alpha` (uchar) [`label` (ushort)], face
`list uchar int vertex_indices`.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from cgisnet.io.errors import FormatError
from cgisnet.io.ply import XYZ_RGB_FIELDS, read_ply, vertex_table, write_ply

log = logging.getLogger(__name__)

_VERTEX_FIELDS = [*XYZ_RGB_FIELDS, ("alpha", "u1")]
_LABEL_FIELD = ("label", "<u2")


def _colours(path: Path, data: np.ndarray) -> np.ndarray:
    rgb = np.stack([data["red"], data["green"], data["blue"]], axis=1)
    if not np.issubdtype(rgb.dtype, np.integer):
        raise FormatError(path, "vertex red/green/blue", "integer (uchar) colours", str(rgb.dtype))
    if rgb.size and (rgb.min() < 0 or rgb.max() > 255):
        raise FormatError(path, "vertex red/green/blue", "values in 0..255", f"{rgb.max()}")
    return rgb.astype(np.uint8)


def read_mesh_vertices(
    path: str | Path, allow_nonfinite: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Vertex positions (N, 3) float32 and colours (N, 3) uint8 of a PLY mesh; faces are ignored.

    A NaN or infinite coordinate is a FormatError unless `allow_nonfinite` (the builder drops such
    vertices and counts them)."""
    path = Path(path)
    required = ("x", "y", "z", "red", "green", "blue")
    finite = () if allow_nonfinite else ("x", "y", "z")
    data = vertex_table(path, read_ply(path), required, finite=finite)
    xyz = np.stack([data["x"], data["y"], data["z"]], axis=1).astype(np.float32)
    return xyz, _colours(path, data)


def read_labels_ply(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`<scan>_vh_clean_2.labels.ply` → (xyz float32 (N,3), rgb uint8 (N,3), nyu40 int64 (N,))."""
    path = Path(path)
    data = vertex_table(path, read_ply(path), ("x", "y", "z", "red", "green", "blue", "label"))
    xyz = np.stack([data["x"], data["y"], data["z"]], axis=1).astype(np.float32)
    label = np.asarray(data["label"])
    if not np.issubdtype(label.dtype, np.integer):
        raise FormatError(path, "vertex property 'label'", "an integer NYU40 id", str(label.dtype))
    return xyz, _colours(path, data), label.astype(np.int64)


def _check_vertices(xyz: np.ndarray, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    xyz = np.asarray(xyz)
    rgb = np.asarray(rgb)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise ValueError(f"xyz must have shape (N, 3), got {xyz.shape}")
    if rgb.shape != xyz.shape:
        raise ValueError(f"rgb must have shape {xyz.shape}, got {rgb.shape}")
    if rgb.dtype != np.uint8:
        if not np.issubdtype(rgb.dtype, np.integer) or (
            rgb.size and (rgb.min() < 0 or rgb.max() > 255)
        ):
            raise ValueError(f"rgb must be uint8 (or integers in 0..255), got {rgb.dtype}")
    return xyz.astype(np.float32), rgb.astype(np.uint8)


def _vertex_block(xyz: np.ndarray, rgb: np.ndarray, fields: list) -> np.ndarray:
    block = np.empty(len(xyz), np.dtype(fields))
    for k, axis in enumerate("xyz"):
        block[axis] = xyz[:, k]
    for k, channel in enumerate(("red", "green", "blue")):
        block[channel] = rgb[:, k]
    block["alpha"] = 255
    return block


def _faces(faces: np.ndarray | None) -> np.ndarray:
    """ScanNet's meshes always have a face element (possibly empty)."""
    return np.zeros((0, 3), np.int32) if faces is None else faces


def write_mesh_ply(
    path: str | Path, xyz: np.ndarray, rgb: np.ndarray, faces: np.ndarray | None = None
) -> None:
    """Write a mesh in the `_vh_clean.ply` / `_vh_clean_2.ply` layout (binary little-endian)."""
    xyz, rgb = _check_vertices(xyz, rgb)
    write_ply(path, _vertex_block(xyz, rgb, _VERTEX_FIELDS), _faces(faces))


def write_labels_ply(
    path: str | Path,
    xyz: np.ndarray,
    rgb: np.ndarray,
    nyu40: np.ndarray,
    faces: np.ndarray | None = None,
) -> None:
    """Write `<scan>_vh_clean_2.labels.ply`: the mesh with a ushort NYU40 `label` per vertex."""
    xyz, rgb = _check_vertices(xyz, rgb)
    nyu40 = np.asarray(nyu40)
    if nyu40.shape != (len(xyz),) or not np.issubdtype(nyu40.dtype, np.integer):
        raise ValueError(f"nyu40 must be an integer array of shape ({len(xyz)},)")
    if nyu40.size and (nyu40.min() < 0 or nyu40.max() > 65535):
        raise ValueError("nyu40 labels must fit in an unsigned 16-bit integer")
    fields = [*_VERTEX_FIELDS, _LABEL_FIELD]
    vertices = _vertex_block(xyz, rgb, fields)
    vertices["label"] = nyu40
    write_ply(path, vertices, _faces(faces))
