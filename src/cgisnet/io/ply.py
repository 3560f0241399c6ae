"""The one PLY reader and writer of the project (keyframe clouds, ScanNet meshes).

Reading goes through `plyfile` (binary or ASCII, any property order) after `ply_header` has checked
the header against the file; any malformed content becomes a `FormatError` naming the file and,
where known, the element, row and property. Writing builds a binary little-endian file with numpy in one go
(plyfile serialises list properties one record at a time in Python, far too slow for a
million-face mesh) and emits standard PLY type names (`float`, `uchar`, `int` …) so any viewer
opens it.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from plyfile import PlyData, PlyElementParseError, PlyHeaderParseError, PlyParseError

from cgisnet.io.atomic import atomic_write_bytes
from cgisnet.io.errors import FormatError, MissingInputError
from cgisnet.io.ply_header import PlyHeader, check_counts, first_bad_ascii_value, scan_header

PLY_TYPES = {
    "|i1": "char",
    "|u1": "uchar",
    "<i2": "short",
    "<u2": "ushort",
    "<i4": "int",
    "<u4": "uint",
    "<f4": "float",
    "<f8": "double",
}
"""numpy dtype string → PLY type name."""

XYZ_RGB_FIELDS: tuple[tuple[str, str], ...] = (
    ("x", "<f4"),
    ("y", "<f4"),
    ("z", "<f4"),
    ("red", "u1"),
    ("green", "u1"),
    ("blue", "u1"),
)
"""The vertex properties every point file of the project starts with (float32 xyz, uchar rgb)."""

FACE_DTYPE = np.dtype([("n", "u1"), ("v", "<i4", (3,))])
"""A triangle as PLY stores it (`list uchar int vertex_indices`): packed, 13 bytes."""

_PARSE_ERRORS = (
    PlyParseError,
    ValueError,
    TypeError,
    EOFError,
    UnicodeDecodeError,
    IndexError,
    OverflowError,
    MemoryError,
)


def read_ply(path: str | Path) -> PlyData:
    """Parse a PLY file (triangle faces memory-mapped when every face is a triangle).

    The header is checked first (`ply_header`): an unknown property type or an element count the
    file cannot hold is refused before plyfile allocates anything. A binary file must end where
    its last element ends. Every failure is a FormatError naming the file and, where known, the
    element, row and property."""
    path = Path(path)
    if not path.is_file():
        raise MissingInputError(f"PLY file not found: {path}")
    header = scan_header(path)
    if header is not None:
        check_counts(path, header)
    try:
        return _parse(path)
    except _PARSE_ERRORS as e:
        raise _parse_error(path, e, header) from e


def _parse(path: Path) -> PlyData:
    with open(path, "rb") as f:
        try:
            ply = PlyData.read(f, known_list_len={"face": {"vertex_indices": 3}})
        except PlyElementParseError as e:
            if "unexpected list length" not in str(e):
                raise
            f.seek(0)
            ply = PlyData.read(f, mmap=False)  # polygons that are not all triangles
        if not ply.text:  # plyfile stops after the last element: the rest would go unread
            end, size = f.tell(), os.fstat(f.fileno()).st_size
            if end != size:
                raise FormatError(
                    path,
                    "end of data",
                    f"the file to end at byte {end}",
                    f"{size - end} more bytes",
                )
    return ply


def _parse_error(path: Path, e: BaseException, header: PlyHeader | None) -> FormatError:
    """The FormatError for a failure inside plyfile, naming what is known of the place."""
    if isinstance(e, FormatError):
        return e
    if isinstance(e, PlyElementParseError):
        where = "data" if e.element is None else f"element {e.element.name}"
        if e.row is not None:
            where += f" row {e.row}"
        if e.prop is not None:
            where += f" property {e.prop.name}"
        return FormatError(path, where, "well-formed values", e.message)
    if isinstance(e, OverflowError) and (bad := first_bad_ascii_value(path, header)):
        return FormatError(path, *bad)
    field = "PLY header" if isinstance(e, PlyHeaderParseError) else "PLY"
    return FormatError(path, field, "a well-formed PLY file", f"{type(e).__name__}: {e}")


def vertex_table(
    path: str | Path, ply: PlyData, required: Sequence[str], finite: Sequence[str] = ()
) -> np.ndarray:
    """The vertex element's structured array, with the `required` properties checked, and the
    float properties named in `finite` holding only finite numbers (a NaN, or an ASCII 1e400 read
    as inf, would otherwise surface far from the file). Meshes leave `finite` empty: the builder
    drops and counts non-finite vertices itself."""
    names = [e.name for e in ply.elements]
    if "vertex" not in names:
        raise FormatError(path, "element vertex", "a vertex element", f"elements {names}")
    data = ply["vertex"].data
    have = data.dtype.names or ()
    for prop in required:
        if prop not in have:
            raise FormatError(path, f"vertex property {prop}", "present", f"properties {have}")
    for prop in finite:
        if prop in have and np.issubdtype(data.dtype[prop], np.floating):
            bad = np.flatnonzero(~np.isfinite(data[prop]))
            if len(bad):
                row = int(bad[0])
                raise FormatError(
                    path,
                    f"element vertex row {row} property {prop}",
                    "a finite number",
                    f"{data[prop][row]} (in {len(bad)} of {len(data)} rows)",
                )
    return data


def triangle_block(faces: np.ndarray, num_vertices: int) -> np.ndarray:
    """(M, 3) vertex indices as the packed PLY face records."""
    faces = np.asarray(faces)
    if faces.ndim != 2 or faces.shape[1] != 3 or not np.issubdtype(faces.dtype, np.integer):
        raise ValueError(f"faces must be an integer array of shape (M, 3), got {faces.shape}")
    if faces.size and (faces.min() < 0 or faces.max() >= num_vertices):
        raise ValueError(f"face vertex indices must lie in 0..{num_vertices - 1}")
    block = np.empty(len(faces), FACE_DTYPE)
    block["n"] = 3
    block["v"] = faces
    return block


def ply_bytes(
    vertices: np.ndarray, faces: np.ndarray | None = None, comments: Sequence[str] = ()
) -> bytes:
    """The bytes of a binary little-endian PLY: `vertices` is a structured array (one field per
    property, little-endian types of `PLY_TYPES`), `faces` (M, 3) triangles or None for no face
    element. Deterministic: the same arrays give the same bytes."""
    lines = ["ply", "format binary_little_endian 1.0", *(f"comment {c}" for c in comments)]
    lines.append(f"element vertex {len(vertices)}")
    for name in vertices.dtype.names:
        lines.append(f"property {PLY_TYPES[vertices.dtype[name].str]} {name}")
    body = vertices.tobytes()
    if faces is not None:
        block = triangle_block(faces, len(vertices))
        lines += [f"element face {len(block)}", "property list uchar int vertex_indices"]
        body += block.tobytes()
    lines.append("end_header")
    return ("\n".join(lines) + "\n").encode("ascii") + body


def write_ply(
    path: str | Path,
    vertices: np.ndarray,
    faces: np.ndarray | None = None,
    comments: Sequence[str] = (),
) -> None:
    """`ply_bytes` written atomically (temp file in the same folder, then rename)."""
    atomic_write_bytes(Path(path), ply_bytes(vertices, faces, comments))
