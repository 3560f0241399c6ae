"""`Scan` and `ScanNetRoot` on hand-made scan folders (.sens only, export, meshes, labels)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from PIL import Image

from cgisnet.io.errors import FormatError
from cgisnet.scannet import Scan, ScanNetRoot, export_sens, write_frame, write_mesh_ply

TSV = (
    "id\traw_category\tcategory\tcount\tnyu40id\teigen13id\tnyuClass\tnyu40class\n"
    "1\twall\twall\t10\t1\t12\twall\twall\n"
    "2\tchair\tchair\t10\t5\t4\tchair\tchair\n"
    "3\tceiling\tceiling\t10\t22\t3\tceiling\tceiling\n"
    "4\tkitchen cabinets\tkitchen cabinet\t10\t3\t6\tcabinet\tcabinet\n"
)


def test_sens_only_and_export_give_identical_frames(tmp_path, hand_sens):
    sens_scan = Scan(hand_sens.path.parent)
    assert sens_scan.source == "sens" and sens_scan.scan_id == "scene0007_01"
    assert sens_scan.scene_id == "scene0007"
    exported = tmp_path / "export" / "scene0007_01"
    export_sens(hand_sens.path, exported)
    exp_scan = Scan(exported)
    assert exp_scan.source == "export"
    assert sens_scan.frame_ids() == exp_scan.frame_ids() == [0, 1, 2, 3]
    assert sens_scan.color_intrinsics == exp_scan.color_intrinsics
    assert sens_scan.depth_intrinsics == exp_scan.depth_intrinsics
    assert sens_scan.color_intrinsics.fx == 30.0 and sens_scan.depth_intrinsics.width == 12
    ids_a, poses_a = sens_scan.poses()
    ids_b, poses_b = exp_scan.poses()
    np.testing.assert_array_equal(ids_a, ids_b)
    np.testing.assert_array_equal(poses_a, poses_b)
    for a, b in zip(sens_scan.frames(), exp_scan.frames(), strict=True):
        assert a.index == b.index and a.valid == b.valid
        np.testing.assert_array_equal(a.color, b.color)
        np.testing.assert_array_equal(a.depth_mm, b.depth_mm)
        np.testing.assert_array_equal(a.pose, b.pose)
    f = sens_scan.frame(1)
    np.testing.assert_array_equal(f.depth_mm, hand_sens.depths[1])
    assert f.depth_m.dtype == np.float32 and f.depth_m[2, 3] == np.float32(
        hand_sens.depths[1][2, 3] / 1000.0
    )
    np.testing.assert_array_equal(sens_scan.pose(3), hand_sens.poses[3])
    np.testing.assert_array_equal(exp_scan.pose(3), hand_sens.poses[3])
    assert sens_scan.info.num_depth_frames == exp_scan.info.num_depth_frames == 4


def test_invalid_poses_are_flagged(hand_sens):
    scan = Scan(hand_sens.path.parent)
    frames = {f.index: f for f in scan.frames()}
    assert [i for i, f in frames.items() if not f.valid] == [2]
    assert np.all(np.isneginf(frames[2].pose))
    assert scan.valid_frame_ids() == [0, 1, 3]


def test_export_preferred_and_gaps_with_step(tmp_path, hand_sens):
    scan_dir = hand_sens.path.parent
    export_sens(hand_sens.path, scan_dir, frame_step=2)  # beside the .sens: ids 0, 2
    scan = Scan(scan_dir)
    assert scan.source == "export" and scan.frame_ids() == [0, 2]
    assert scan.frame_ids(step=2, start=2) == [2]
    assert [f.index for f in scan.frames(step=4)] == [0]
    with pytest.raises(KeyError):
        scan.frame(1)  # in the .sens but not in the export that takes precedence
    assert not scan.frame(2).valid


def test_step_and_start_on_sens(hand_sens):
    scan = Scan(hand_sens.path.parent)
    assert scan.frame_ids(step=2, start=1) == [1, 3]
    assert [f.index for f in scan.frames(step=2, start=1)] == [1, 3]


def test_corrupt_frame_skipped_and_counted(tmp_path, hand):
    (tmp_path / "s0").mkdir()
    hand.write_hand_sens(tmp_path / "s0" / "s0.sens", depth_override={1: b"bad"})
    scan = Scan(tmp_path / "s0")
    with pytest.raises(FormatError, match="frame 1 depth"):
        list(scan.frames())
    assert [f.index for f in scan.frames(skip_corrupt=True)] == [0, 2, 3]
    assert [i for i, _ in scan.skipped_frames] == [1]


def test_truncated_sens_raises_through_scan(tmp_path, hand):
    (tmp_path / "s1").mkdir()
    layout = hand.write_hand_sens(tmp_path / "s1" / "s1.sens")
    layout.path.write_bytes(layout.path.read_bytes()[: layout.frame_offsets[2] + 10])
    scan = Scan(tmp_path / "s1")
    with pytest.raises(FormatError, match="frame 2"):
        list(scan.frames(skip_corrupt=True))
    with pytest.raises(FormatError, match="frame 2"):
        scan.poses()


def test_resized_export_scales_the_cameras(tmp_path, hand_sens):
    scan_dir = tmp_path / "small"
    export_sens(hand_sens.path, scan_dir)
    for i in range(4):  # what SensReader's export with image_size does to colour
        path = scan_dir / "color" / f"{i}.jpg"
        with Image.open(path) as img:
            img.resize((12, 8)).save(path)
    scan = Scan(scan_dir)
    assert (scan.color_intrinsics.width, scan.color_intrinsics.height) == (12, 8)
    assert scan.color_intrinsics.fx == pytest.approx(15.0)
    assert scan.frame(0).color.shape == (8, 12, 3)
    Image.fromarray(np.zeros((5, 5, 3), np.uint8)).save(scan_dir / "color" / "3.jpg")
    with pytest.raises(FormatError, match="frame 3 colour"):
        scan.frame(3)


def _mesh_scan(root, name="scene0001_00"):
    scan_dir = root / "scans" / name
    scan_dir.mkdir(parents=True)
    xyz = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0, 0, 1], [2, 2, 2]], np.float32)
    rgb = np.arange(18, dtype=np.uint8).reshape(6, 3)
    write_mesh_ply(scan_dir / f"{name}_vh_clean.ply", xyz, rgb)
    return scan_dir, xyz, rgb


def test_reconstruction_from_aggregation_and_segs(tmp_path):
    scan_dir, xyz, rgb = _mesh_scan(tmp_path)
    (tmp_path / "scannetv2-labels.combined.tsv").write_text(TSV)  # the grand-parent: the root
    (scan_dir / "scene0001_00_vh_clean.segs.json").write_text(
        json.dumps({"params": {}, "sceneId": "scene0001_00", "segIndices": [7, 7, 8, 9, 10, 11]})
    )
    groups = [
        {"id": 0, "objectId": 0, "segments": [7], "label": "wall"},
        {"id": 1, "objectId": 1, "segments": [8, 9], "label": "kitchen cabinets"},
        # ceiling is nyu40 22, outside the 20-set: skipped, so it cannot overwrite segment 9
        {"id": 2, "objectId": 2, "segments": [9, 10], "label": "ceiling"},
        {"id": 3, "objectId": 3, "segments": [11], "label": "unheard-of thing"},
    ]
    (scan_dir / "scene0001_00_vh_clean.aggregation.json").write_text(
        json.dumps(
            {"sceneId": "scene0001_00", "appId": "x", "segGroups": groups, "segmentsFile": "s"}
        )
    )
    scan = Scan(scan_dir)
    assert scan.source == "none" and scan.has_labels
    rec = scan.reconstruction()
    np.testing.assert_array_equal(rec.xyz, xyz)
    np.testing.assert_array_equal(rec.rgb, rgb)
    assert rec.nyu40.dtype == np.int64
    np.testing.assert_array_equal(rec.nyu40, [1, 1, 3, 3, 0, 0])
    with pytest.raises(FileNotFoundError):
        scan.frame_ids()
    # segIndices must cover every vertex
    (scan_dir / "scene0001_00_vh_clean.segs.json").write_text(json.dumps({"segIndices": [7, 7]}))
    with pytest.raises(FormatError) as e:
        Scan(scan_dir).reconstruction()
    assert e.value.field == "segIndices" and "6 entries" in e.value.expected


def test_reconstruction_falls_back_to_labels_ply(tmp_path):
    scan_dir, xyz, _ = _mesh_scan(tmp_path)
    # A hand-written low-res labels mesh: 3 vertices near parts of the high-res one.
    (scan_dir / "scene0001_00_vh_clean_2.labels.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\nproperty uchar alpha\n"
        "property ushort label\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n"
        "0.1 0 0 1 2 3 255 5\n1 1 0.1 1 2 3 255 22\n2 2 1.9 1 2 3 255 39\n"
    )
    scan = Scan(scan_dir, label_map=None)
    assert scan.has_labels
    rec = scan.reconstruction("high")
    # Each vertex takes the label of its nearest labelled vertex (brute force here); 22 (ceiling)
    # is outside the 20-set and becomes 0.
    lab_xyz = np.array([[0.1, 0, 0], [1, 1, 0.1], [2, 2, 1.9]])
    lab = np.array([5, 0, 39])
    expected = [lab[np.argmin(((lab_xyz - p) ** 2).sum(1))] for p in xyz]
    assert expected == [5, 5, 5, 0, 5, 39]
    np.testing.assert_array_equal(rec.nyu40, expected)
    # low resolution: the labels PLY is that mesh, labels used as they are
    shutil.copy(
        scan_dir / "scene0001_00_vh_clean_2.labels.ply", scan_dir / "scene0001_00_vh_clean_2.ply"
    )
    low = scan.reconstruction("low")
    np.testing.assert_array_equal(low.nyu40, [5, 0, 39])
    with pytest.raises(ValueError):
        scan.reconstruction("medium")


def test_unlabelled_reconstruction(tmp_path):
    scan_dir, _, _ = _mesh_scan(tmp_path, "scene0707_00")
    scan = Scan(scan_dir)
    assert not scan.has_labels and scan.reconstruction().nyu40 is None
    with pytest.raises(FileNotFoundError):
        scan.reconstruction("low")


def test_scannet_root(tmp_path, hand):
    root = tmp_path / "ScanNet"
    _mesh_scan(root, "scene0001_00")
    test_dir = root / "scans_test" / "scene0707_00"
    test_dir.mkdir(parents=True)
    hand.write_hand_sens(test_dir / "scene0707_00.sens", num_frames=2)
    (root / "scans" / "input_pcd").mkdir()  # not a scan folder
    (root / "scannetv2-labels.combined.tsv").write_text(TSV)
    bench = root / "Tasks" / "Benchmark"
    bench.mkdir(parents=True)
    (bench / "scannetv2_train.txt").write_text("scene0001_00\n")
    (bench / "scannetv2_test.txt").write_text("scene0707_00\n")
    r = ScanNetRoot(root)
    assert list(r.scan_dirs()) == ["scene0001_00", "scene0707_00"]
    assert r.splits() == {"train": ["scene0001_00"], "test": ["scene0707_00"]}
    assert r.label_map.raw_to_nyu40["chair"] == 5
    scan = r.scan("scene0707_00")
    assert scan.source == "sens" and len(scan.frame_ids()) == 2
    assert scan.label_map is r.label_map
    with pytest.raises(KeyError):
        r.scan("scene9999_00")
    # A folder that directly holds scan folders.
    flat = tmp_path / "flat"
    write_frame(flat / "office_00", 0, hand.smooth_color(0), hand.depth_image(0), hand.pose_of(0))
    assert list(ScanNetRoot(flat).scan_dirs()) == ["office_00"]
    assert ScanNetRoot(flat).label_map is None and ScanNetRoot(flat).splits() == {}
