"""Label files whose values escape the readers' checks (found by the fuzz harness, issue #12)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cgisnet.io.errors import FormatError
from cgisnet.scannet.annotations import read_aggregation
from cgisnet.scannet.mesh import write_labels_ply
from cgisnet.scannet.reconstruction import ScanFiles, _ply_labels


@pytest.mark.parametrize("value", ["Infinity", "-Infinity", "1e400"])
def test_an_infinite_group_id_is_a_format_error(tmp_path, value):
    path = tmp_path / "scene0000_00.aggregation.json"
    text = json.dumps({"segGroups": [{"id": 0, "segments": [1], "label": "chair"}]})
    path.write_text(text.replace('"id": 0', f'"id": {value}'))
    with pytest.raises(FormatError, match=r"aggregation\.json: segGroups\[0\]\.id"):
        read_aggregation(path)


def test_a_labels_ply_with_non_finite_positions_is_a_format_error(tmp_path):
    scan = tmp_path / "scene0000_00"
    scan.mkdir()
    xyz = np.arange(30, dtype=np.float32).reshape(10, 3)
    rgb = np.full((10, 3), 128, np.uint8)
    files = ScanFiles(scan)
    write_labels_ply(files.labels_ply, xyz, rgb, np.arange(10, dtype=np.int64) % 5)
    raw = bytearray(files.labels_ply.read_bytes())
    body = raw.index(b"end_header\n") + len(b"end_header\n")
    raw[body : body + 4] = np.float32(np.nan).tobytes()  # vertex 0's x
    files.labels_ply.write_bytes(bytes(raw))
    mesh_xyz = xyz + 0.5  # another mesh: labels are carried by nearest position
    with pytest.raises(FormatError, match=r"labels\.ply: vertex x/y/z"):
        _ply_labels(files, mesh_xyz)
