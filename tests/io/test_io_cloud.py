"""The keyframe cloud PLY: round trip, exact bytes, standard readers, the authors' variant."""

from __future__ import annotations

import numpy as np
import plyfile
import pytest

from cgisnet.io.cloud import cloud_ply_bytes, read_cloud_ply, write_cloud_ply
from cgisnet.io.errors import FormatError


def _cloud(rng, n=50):
    return (
        rng.normal(0, 1, (n, 3)).astype(np.float32),
        rng.integers(0, 256, (n, 3)).astype(np.uint8),
        rng.choice([0, 1, 5, 39], n).astype(np.int32),
    )


def test_round_trip_and_standard_reader(tmp_path):
    rng = np.random.default_rng(0)
    xyz, rgb, lab = _cloud(rng)
    c = np.array([0.1, -2.0, 3.333333333333])
    path = tmp_path / "a.ply"
    write_cloud_ply(path, xyz, rgb, lab, c)
    back = read_cloud_ply(path)
    np.testing.assert_array_equal(back.xyz, xyz)
    np.testing.assert_array_equal(back.rgb, rgb)
    np.testing.assert_array_equal(back.label, lab)
    np.testing.assert_array_equal(back.centroid_camera, c)
    ply = plyfile.PlyData.read(str(path))
    assert ply.header.startswith("ply\nformat binary_little_endian 1.0")
    v = ply["vertex"]
    assert [p.name for p in v.properties] == ["x", "y", "z", "red", "green", "blue", "label"]
    assert v.data["label"].dtype == np.int32 and v.data["red"].dtype == np.uint8
    assert path.read_bytes() == cloud_ply_bytes(xyz, rgb, lab, c)
    assert list(tmp_path.iterdir()) == [path]  # no temp files left behind


def test_reads_the_authors_variant(tmp_path):
    rng = np.random.default_rng(1)
    xyz, rgb, lab = _cloud(rng)
    data = np.empty(
        len(xyz),
        [
            ("x", "f4"),
            ("y", "f4"),
            ("z", "f4"),
            ("red", "u1"),
            ("green", "u1"),
            ("blue", "u1"),
            ("class", "i4"),
        ],
    )
    for k, name in enumerate("xyz"):
        data[name] = xyz[:, k]
    for k, name in enumerate(("red", "green", "blue")):
        data[name] = rgb[:, k]
    data["class"] = lab
    path = tmp_path / "scene0000_00_15_sub.ply"
    plyfile.PlyData([plyfile.PlyElement.describe(data, "vertex")], text=False).write(str(path))
    back = read_cloud_ply(path)
    np.testing.assert_array_equal(back.label, lab)
    assert back.centroid_camera is None


def test_malformed_is_a_format_error(tmp_path):
    bad = tmp_path / "bad.ply"
    bad.write_bytes(
        b"ply\nformat binary_little_endian 1.0\nelement vertex 10\nproperty float x\nend_header\n"
    )
    with pytest.raises(FormatError) as exc:
        read_cloud_ply(bad)
    assert "bad.ply" in str(exc.value)
    junk = tmp_path / "junk.ply"
    junk.write_bytes(b"not a ply")
    with pytest.raises(FormatError):
        read_cloud_ply(junk)
