"""ScanNet meshes: `<scan>_vh_clean.ply`, `<scan>_vh_clean_2.ply` and `<scan>_vh_clean_2.labels.ply`.

Reading goes through `plyfile` (binary or ascii, any property order). Writing builds the binary
little-endian body with numpy in one go: plyfile serialises list properties (the faces) one record
at a time in Python, far too slow for a million-face mesh. The header is ScanNet's own:
vertex `x y z` (float) `red green blue alpha` (uchar) [`label` (ushort)], face
`list uchar int vertex_indices`.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
from plyfile import PlyData, PlyElementParseError, PlyParseError

from cgisnet.atomic import atomic_open
from cgisnet.errors import FormatError

log = logging.getLogger(__name__)

_VERTEX_FIELDS = [
    ("x", "<f4", "float"),
    ("y", "<f4", "float"),
    ("z", "<f4", "float"),
    ("red", "u1", "uchar"),
    ("green", "u1", "uchar"),
    ("blue", "u1", "uchar"),
    ("alpha", "u1", "uchar"),
]
_LABEL_FIELD = ("label", "<u2", "ushort")
_FACE_DTYPE = np.dtype([("n", "u1"), ("v", "<i4", (3,))])  # packed: 13 bytes, as PLY stores it


def read_ply(path: str | Path) -> PlyData:
    """Parse a PLY file; any malformed content becomes a FormatError naming the file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"PLY file not found: {path}")
    try:
        try:
            # Triangle faces of known length let plyfile memory-map them instead of looping.
            return PlyData.read(str(path), known_list_len={"face": {"vertex_indices": 3}})
        except PlyElementParseError as e:
            if "unexpected list length" not in str(e):
                raise
            return PlyData.read(str(path), mmap=False)  # polygons that are not all triangles
    except (PlyParseError, ValueError, TypeError, EOFError, UnicodeDecodeError, IndexError) as e:
        raise FormatError(path, "PLY", "a well-formed PLY file", str(e)) from e


def _vertex_table(path: Path, ply: PlyData, required: tuple[str, ...]) -> np.ndarray:
    names = [e.name for e in ply.elements]
    if "vertex" not in names:
        raise FormatError(path, "element 'vertex'", "a vertex element", f"elements {names}")
    data = ply["vertex"].data
    have = data.dtype.names or ()
    for prop in required:
        if prop not in have:
            raise FormatError(path, f"vertex property '{prop}'", "present", f"properties {have}")
    return data


def _colours(path: Path, data: np.ndarray) -> np.ndarray:
    rgb = np.stack([data["red"], data["green"], data["blue"]], axis=1)
    if not np.issubdtype(rgb.dtype, np.integer):
        raise FormatError(path, "vertex red/green/blue", "integer (uchar) colours", str(rgb.dtype))
    if rgb.size and (rgb.min() < 0 or rgb.max() > 255):
        raise FormatError(path, "vertex red/green/blue", "values in 0..255", f"{rgb.max()}")
    return rgb.astype(np.uint8)


def read_mesh_vertices(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertex positions (N, 3) float32 and colours (N, 3) uint8 of a PLY mesh; faces are ignored."""
    path = Path(path)
    data = _vertex_table(path, read_ply(path), ("x", "y", "z", "red", "green", "blue"))
    xyz = np.stack([data["x"], data["y"], data["z"]], axis=1).astype(np.float32)
    return xyz, _colours(path, data)


def read_labels_ply(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`<scan>_vh_clean_2.labels.ply` → (xyz float32 (N,3), rgb uint8 (N,3), nyu40 int64 (N,))."""
    path = Path(path)
    data = _vertex_table(path, read_ply(path), ("x", "y", "z", "red", "green", "blue", "label"))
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


def _face_block(faces: np.ndarray | None, num_vertices: int) -> np.ndarray:
    if faces is None:
        return np.zeros(0, _FACE_DTYPE)
    faces = np.asarray(faces)
    if faces.ndim != 2 or faces.shape[1] != 3 or not np.issubdtype(faces.dtype, np.integer):
        raise ValueError(f"faces must be an integer array of shape (M, 3), got {faces.shape}")
    if faces.size and (faces.min() < 0 or faces.max() >= num_vertices):
        raise ValueError(f"face vertex indices must lie in 0..{num_vertices - 1}")
    block = np.empty(len(faces), _FACE_DTYPE)
    block["n"] = 3
    block["v"] = faces
    return block


def _write_ply(path: str | Path, vertices: np.ndarray, fields: list, faces: np.ndarray) -> None:
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {len(vertices)}"]
    header += [f"property {ply_type} {name}" for name, _, ply_type in fields]
    header += [f"element face {len(faces)}", "property list uchar int vertex_indices", "end_header"]
    with atomic_open(path, "wb") as f:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        f.write(vertices.tobytes())
        f.write(faces.tobytes())


def _vertex_block(xyz: np.ndarray, rgb: np.ndarray, fields: list) -> np.ndarray:
    block = np.empty(len(xyz), np.dtype([(name, dt) for name, dt, _ in fields]))
    for k, axis in enumerate("xyz"):
        block[axis] = xyz[:, k]
    for k, channel in enumerate(("red", "green", "blue")):
        block[channel] = rgb[:, k]
    block["alpha"] = 255
    return block


def write_mesh_ply(
    path: str | Path, xyz: np.ndarray, rgb: np.ndarray, faces: np.ndarray | None = None
) -> None:
    """Write a mesh in the `_vh_clean.ply` / `_vh_clean_2.ply` layout (binary little-endian)."""
    xyz, rgb = _check_vertices(xyz, rgb)
    vertices = _vertex_block(xyz, rgb, _VERTEX_FIELDS)
    _write_ply(path, vertices, _VERTEX_FIELDS, _face_block(faces, len(xyz)))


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
    _write_ply(path, vertices, fields, _face_block(faces, len(xyz)))
