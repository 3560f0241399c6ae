"""Malformed PLY files: every failure is a FormatError naming the file (and the element / property
where it is known); header counts are checked against the file size before anything is parsed."""

from __future__ import annotations

import struct
import time

import numpy as np
import pytest

from cgisnet.io.cloud import read_cloud_ply, write_cloud_ply
from cgisnet.io.errors import FormatError
from cgisnet.io.ply import read_ply

ASCII_HEADER = (
    "ply\nformat ascii 1.0\nelement vertex {n}\n"
    "property float x\nproperty float y\nproperty float z\n"
    "property uchar red\nproperty uchar green\nproperty uchar blue\n"
    "element face {m}\nproperty list uchar int vertex_indices\nend_header\n"
)
ASCII_BODY = "0 0 0 1 2 3\n1 0 0 4 5 6\n0 1 0 7 8 9\n3 0 1 2\n"


def _ascii(tmp_path, body=ASCII_BODY, n=3, m=1, name="a.ply"):
    path = tmp_path / name
    path.write_text(ASCII_HEADER.format(n=n, m=m) + body)
    return path


def _binary_cloud(tmp_path, n=5, name="c.ply"):
    path = tmp_path / name
    xyz = np.arange(3 * n, dtype=np.float32).reshape(n, 3)
    write_cloud_ply(path, xyz, np.zeros((n, 3), np.uint8), np.arange(n, dtype=np.int32))
    return path


def _binary_mesh(faces: list[list[int]], extra: bytes = b"") -> bytes:
    header = (
        "ply\nformat binary_little_endian 1.0\nelement vertex 4\n"
        "property float x\nproperty float y\nproperty float z\n"
        f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    body = b"".join(struct.pack("<3f", k, 0, 0) for k in range(4))
    for face in faces:
        body += struct.pack(f"<B{len(face)}i", len(face), *face)
    return header.encode() + body + extra


def test_well_formed_ascii_mesh_still_reads(tmp_path):
    ply = read_ply(_ascii(tmp_path))
    assert len(ply["vertex"].data) == 3 and len(ply["face"].data) == 1


def test_ascii_value_out_of_range_names_file_element_and_property(tmp_path):
    path = _ascii(tmp_path, ASCII_BODY.replace("4 5 6", "4 300 6"))
    with pytest.raises(FormatError) as e:
        read_ply(path)
    assert e.value.path == path and str(path) in str(e.value)
    assert "element vertex" in e.value.field and "green" in e.value.field
    assert "row 1" in e.value.field and "300" in str(e.value)


def test_ascii_huge_count_is_refused_before_parsing(tmp_path):
    path = _ascii(tmp_path, n=2**31)
    start = time.perf_counter()
    with pytest.raises(FormatError) as e:
        read_ply(path)
    assert time.perf_counter() - start < 5.0  # no 30 GB allocation first (took ~20 s)
    assert e.value.field == "element vertex count" and str(2**31) in str(e.value)
    assert str(path) in str(e.value)


@pytest.mark.parametrize("count", [2**31, 10**8, 6])
def test_binary_count_beyond_the_file_is_refused(tmp_path, count):
    path = _binary_cloud(tmp_path)
    path.write_bytes(
        path.read_bytes().replace(b"element vertex 5", f"element vertex {count}".encode())
    )
    with pytest.raises(FormatError) as e:
        read_ply(path)
    assert e.value.field == "element vertex count" and str(count) in str(e.value)


def test_binary_truncated_body_names_the_element(tmp_path):
    path = _binary_cloud(tmp_path)
    path.write_bytes(path.read_bytes()[:-3])
    with pytest.raises(FormatError) as e:
        read_cloud_ply(path)
    assert e.value.field == "element vertex count" and "bytes" in str(e.value)


def test_binary_trailing_bytes_are_refused(tmp_path):
    path = _binary_cloud(tmp_path)
    path.write_bytes(path.read_bytes() + b"\x00" * 17)
    with pytest.raises(FormatError) as e:
        read_cloud_ply(path)
    assert e.value.field == "end of data" and "17" in str(e.value)


def test_binary_mesh_with_polygons_exact_size_and_trailing_bytes(tmp_path):
    ok = tmp_path / "ok.ply"
    ok.write_bytes(_binary_mesh([[0, 1, 2], [0, 1, 2, 3]]))  # a quad: the non-mmap path
    assert len(read_ply(ok)["face"].data) == 2
    tri = tmp_path / "tri.ply"
    tri.write_bytes(_binary_mesh([[0, 1, 2]], extra=b"junk"))
    with pytest.raises(FormatError, match="end of data"):
        read_ply(tri)
    quad = tmp_path / "quad.ply"
    quad.write_bytes(_binary_mesh([[0, 1, 2], [0, 1, 2, 3]], extra=b"junk"))
    with pytest.raises(FormatError, match="end of data"):
        read_ply(quad)


def test_unknown_property_type_names_the_property(tmp_path):
    path = tmp_path / "t.ply"
    path.write_text(ASCII_HEADER.format(n=3, m=1).replace("float z", "float17 z") + ASCII_BODY)
    with pytest.raises(FormatError) as e:
        read_ply(path)
    assert e.value.field == "element vertex property z" and e.value.found == "float17"


def test_negative_count_is_refused(tmp_path):
    with pytest.raises(FormatError) as e:
        read_ply(_ascii(tmp_path, m=-1))
    assert e.value.field == "element face count"


@pytest.mark.parametrize("value", ["nan", "inf", "1e400", "-inf"])
def test_non_finite_cloud_point_names_the_file(tmp_path, value):
    path = tmp_path / "q.ply"
    header = ASCII_HEADER.split("element face")[0].format(n=2) + "end_header\n"
    path.write_text(header + f"0 {value} 0 1 2 3\n1 1 1 4 5 6\n")
    with pytest.raises(FormatError) as e:
        read_cloud_ply(path)
    assert e.value.path == path and "property y" in e.value.field and "row 0" in str(e.value)


def test_nan_point_in_a_binary_cloud(tmp_path):
    path = tmp_path / "n.ply"
    xyz = np.zeros((4, 3), np.float32)
    xyz[2, 0] = np.nan
    write_cloud_ply(path, xyz, np.zeros((4, 3), np.uint8), np.zeros(4, np.int32))
    with pytest.raises(FormatError, match="property x"):
        read_cloud_ply(path)


@pytest.mark.parametrize("count", ["--1", "1-", "²", "0x10"])
def test_an_element_count_that_is_no_integer_is_a_format_error(tmp_path, count):
    path = tmp_path / "odd_count.ply"
    path.write_bytes(
        f"ply\nformat ascii 1.0\nelement vertex {count}\nproperty float x\nend_header\n".encode()
        + b"1\n"
    )
    with pytest.raises(FormatError, match=r"odd_count\.ply"):
        read_ply(path)
