"""PLY meshes: hand-written ascii / struct-packed binary files, and the writers read by plyfile."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from plyfile import PlyData

from cgisnet.io.errors import FormatError
from cgisnet.scannet import read_labels_ply, read_mesh_vertices, write_labels_ply, write_mesh_ply


def _binary_ply(n: int, with_label: bool = False, drop: str | None = None) -> bytes:
    props = [("x", "float", "f"), ("y", "float", "f"), ("z", "float", "f"), ("red", "uchar", "B"),
             ("green", "uchar", "B"), ("blue", "uchar", "B"), ("alpha", "uchar", "B")]  # fmt: skip
    if with_label:
        props.append(("label", "ushort", "H"))
    props = [p for p in props if p[0] != drop]
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {n}"]
    header += [f"property {t} {name}" for name, t, _ in props]
    header += ["element face 1", "property list uchar int vertex_indices", "end_header"]
    body = b""
    for k in range(n):
        values = {
            "x": k * 0.5,
            "y": -k,
            "z": 2.0,
            "red": k,
            "green": 100 + k,
            "blue": 250,
            "alpha": 255,
            "label": 3 * k,
        }
        body += struct.pack(
            "<" + "".join(c for _, _, c in props), *(values[name] for name, _, _ in props)
        )
    body += struct.pack("<B3i", 3, 0, 1, 2)
    return ("\n".join(header) + "\n").encode() + body


def test_read_ascii_mesh(tmp_path, hand):
    path = tmp_path / "scene_vh_clean_2.ply"
    path.write_text(hand.PLY_ASCII_MESH)
    xyz, rgb = read_mesh_vertices(path)
    assert xyz.dtype == np.float32 and rgb.dtype == np.uint8
    np.testing.assert_array_equal(xyz, [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.5]])
    np.testing.assert_array_equal(rgb, [[255, 0, 0], [0, 255, 0], [0, 0, 255], [10, 20, 30]])


def test_read_binary_mesh_and_labels(tmp_path):
    path = tmp_path / "m.ply"
    path.write_bytes(_binary_ply(5, with_label=True))
    xyz, rgb = read_mesh_vertices(path)
    np.testing.assert_array_equal(xyz[:, 0], [0, 0.5, 1, 1.5, 2])
    np.testing.assert_array_equal(rgb[:, 1], [100, 101, 102, 103, 104])
    xyz2, rgb2, nyu40 = read_labels_ply(path)
    np.testing.assert_array_equal(rgb2, rgb)
    np.testing.assert_array_equal(xyz2, xyz)
    assert nyu40.dtype == np.int64
    np.testing.assert_array_equal(nyu40, [0, 3, 6, 9, 12])


@pytest.mark.parametrize("missing", ["red", "blue", "z"])
def test_missing_vertex_property(tmp_path, missing):
    path = tmp_path / "m.ply"
    path.write_bytes(_binary_ply(3, drop=missing))
    with pytest.raises(FormatError) as e:
        read_mesh_vertices(path)
    assert e.value.field == f"vertex property {missing}" and "m.ply" in str(e.value)


def test_labels_ply_without_label(tmp_path):
    path = tmp_path / "l.ply"
    path.write_bytes(_binary_ply(3))
    with pytest.raises(FormatError, match="vertex property label"):
        read_labels_ply(path)


@pytest.mark.parametrize("cut", [20, 300, -7])
def test_corrupt_or_truncated_ply(tmp_path, cut):
    path = tmp_path / "t.ply"
    path.write_bytes(_binary_ply(10)[:cut])
    with pytest.raises(FormatError) as e:
        read_mesh_vertices(path)
    assert "t.ply" in str(e.value)


def test_not_a_ply(tmp_path):
    path = tmp_path / "n.ply"
    path.write_bytes(b"\x00\x01 definitely not a ply")
    with pytest.raises(FormatError, match="PLY"):
        read_mesh_vertices(path)
    with pytest.raises(FileNotFoundError):
        read_mesh_vertices(tmp_path / "absent.ply")


def test_write_mesh_ply_read_by_plyfile(tmp_path):
    rng = np.random.default_rng(1)
    xyz = rng.normal(size=(50, 3)).astype(np.float32)
    rgb = rng.integers(0, 256, (50, 3)).astype(np.uint8)
    faces = rng.integers(0, 50, (30, 3))
    path = tmp_path / "sub" / "scene_vh_clean.ply"
    write_mesh_ply(path, xyz, rgb, faces)
    ply = PlyData.read(str(path), mmap=False)  # plyfile, not our reader
    assert not ply.text and ply.byte_order == "<"
    v = ply["vertex"].data
    assert v.dtype.names == ("x", "y", "z", "red", "green", "blue", "alpha")
    np.testing.assert_array_equal(np.stack([v["x"], v["y"], v["z"]], 1), xyz)
    np.testing.assert_array_equal(np.stack([v["red"], v["green"], v["blue"]], 1), rgb)
    assert np.all(v["alpha"] == 255)
    np.testing.assert_array_equal(np.stack(ply["face"].data["vertex_indices"]), faces)
    got_xyz, got_rgb = read_mesh_vertices(path)
    np.testing.assert_array_equal(got_xyz, xyz)
    np.testing.assert_array_equal(got_rgb, rgb)
    write_mesh_ply(tmp_path / "nofaces.ply", xyz, rgb)
    assert len(PlyData.read(str(tmp_path / "nofaces.ply"))["face"].data) == 0


def test_write_labels_ply(tmp_path):
    xyz = np.arange(12, dtype=np.float32).reshape(4, 3)
    rgb = np.full((4, 3), 7, np.uint8)
    nyu40 = np.array([0, 1, 39, 40])
    write_labels_ply(tmp_path / "l.ply", xyz, rgb, nyu40, faces=np.array([[0, 1, 2]]))
    ply = PlyData.read(str(tmp_path / "l.ply"))
    assert str(ply["vertex"].ply_property("label")) == "property ushort label"
    np.testing.assert_array_equal(ply["vertex"].data["label"], nyu40)
    _, _, got = read_labels_ply(tmp_path / "l.ply")
    np.testing.assert_array_equal(got, nyu40)


def test_writer_rejects_bad_input(tmp_path):
    xyz = np.zeros((3, 3), np.float32)
    with pytest.raises(ValueError):
        write_mesh_ply(tmp_path / "a.ply", xyz, np.zeros((2, 3), np.uint8))
    with pytest.raises(ValueError):
        write_mesh_ply(
            tmp_path / "a.ply", xyz, np.zeros((3, 3), np.uint8), faces=np.array([[0, 1, 3]])
        )
    with pytest.raises(ValueError):
        write_mesh_ply(tmp_path / "a.ply", xyz, np.full((3, 3), 300))
    assert not (tmp_path / "a.ply").exists()


def test_binary_mesh_with_quad_faces(tmp_path):
    data = _binary_ply(3)
    data = data.replace(b"element face 1", b"element face 2")
    data += struct.pack("<B4i", 4, 0, 1, 2, 0)  # a quad after the triangle: no memory map
    (tmp_path / "q.ply").write_bytes(data)
    xyz, _ = read_mesh_vertices(tmp_path / "q.ply")
    np.testing.assert_array_equal(xyz[:, 1], [0, -1, -2])
