"""A scan with a bad pose file or a depth image of the wrong size: that frame is skipped and counted,
the rest of the scan is used; a scan whose cameras cannot match its images is refused."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from PIL import Image

from cgisnet.geometry import is_valid_pose
from cgisnet.io.errors import FormatError
from cgisnet.scannet import Scan, export_sens, read_info, write_info, write_mesh_ply
from cgisnet.scannetpr.clouds import build_scan
from cgisnet.scannetpr.config import BuildConfig
from cgisnet.scannetpr.frames import SKIP_INVALID_POSE, ScanFrames

BAD_POSES = {
    1: "this is not a pose\n",
    3: "",
    0: "1 0 0 0\n0 1 0 0\n0 0 1 0\n",  # 3 x 4
}


@pytest.fixture
def exported(tmp_path, hand_sens):
    """The hand-made scan exported (colour, depth, pose, intrinsics, info) beside a small mesh."""
    scan_dir = tmp_path / "scans" / "scene0007_01"
    export_sens(hand_sens.path, scan_dir)
    xyz = np.random.default_rng(0).uniform(-2, 2, (200, 3)).astype(np.float32)
    write_mesh_ply(scan_dir / "scene0007_01_vh_clean.ply", xyz, np.zeros((200, 3), np.uint8))
    return scan_dir


def _break_poses(scan_dir, which):
    for i in which:
        (scan_dir / "pose" / f"{i}.txt").write_text(BAD_POSES[i])


@pytest.mark.parametrize("which", [(1,), (3,), (0,), (0, 1, 3)])
def test_unreadable_pose_file_skips_only_its_frame(exported, which):
    _break_poses(exported, which)
    scan = Scan(exported)
    ids, poses = scan.poses()
    assert list(ids) == [0, 1, 2, 3]
    invalid = {int(i) for i, p in zip(ids, poses, strict=True) if not is_valid_pose(p)}
    assert invalid == {2, *which}  # frame 2 is the fixture's lost tracking (-inf)
    assert scan.valid_frame_ids() == sorted({0, 1, 3} - set(which))
    assert sorted(scan.unreadable_poses) == sorted(which)
    for i in which:
        assert f"pose/{i}.txt" in scan.unreadable_poses[i]
        assert not scan.frame(i).valid
    assert [f.valid for f in scan.frames()] == [i not in invalid for i in range(4)]


def test_unreadable_pose_counts_as_an_invalid_pose_in_the_build(exported, tmp_path):
    _break_poses(exported, (1, 3))
    cfg = BuildConfig(frame_step=1)
    frames = ScanFrames.open(exported, cfg)
    assert frames.cut(1).skip == SKIP_INVALID_POSE
    record = build_scan(exported, tmp_path / "build", cfg, None)
    assert record["status"] == "ok"
    assert record["skipped"][SKIP_INVALID_POSE] == 3  # frames 1, 3 and the lost-tracking frame 2


def _write_depth(scan_dir, i, width, height):
    depth = np.full((height, width), 1500, np.uint16)
    Image.fromarray(depth).save(scan_dir / "depth" / f"{i}.png")


def test_depth_image_of_another_size_is_skipped_and_counted(exported):
    _write_depth(exported, 2, 12, 6)  # 12x8 expected: another aspect ratio
    scan = Scan(exported)
    with pytest.raises(FormatError) as e:
        scan.depth_mm(2)
    assert e.value.path == exported / "depth" / "2.png"
    assert e.value.field == "frame 2 depth" and "12x8" in e.value.expected
    assert e.value.found == "12x6"
    assert [f.index for f in scan.frames(skip_corrupt=True)] == [0, 1, 3]
    assert [i for i, _ in scan.skipped_frames] == [2]
    assert scan.depth_mm(1).shape == (8, 12)


def test_an_odd_first_depth_image_does_not_stretch_the_camera(exported):
    _write_depth(exported, 0, 12, 6)
    scan = Scan(exported)
    d = scan.depth_intrinsics
    assert (d.width, d.height, d.fx, d.fy) == (12, 8, 15.0, 15.5)
    assert [f.index for f in scan.frames(skip_corrupt=True)] == [1, 2, 3]
    assert [i for i, _ in scan.skipped_frames] == [0]


def test_a_resized_export_still_scales_the_depth_camera_evenly(exported):
    for i in range(4):
        _write_depth(exported, i, 6, 4)  # every image halved: SensReader's image_size
    scan = Scan(exported)
    d = scan.depth_intrinsics
    assert (d.width, d.height) == (6, 4) and d.fx == pytest.approx(7.5)
    assert len(list(scan.frames())) == 4


def _info_with_depth_size(scan_dir, width, height):
    info_path = scan_dir / f"{scan_dir.name}.txt"
    info = read_info(info_path)
    depth = dataclasses.replace(info.depth_intrinsics, width=width, height=height)
    write_info(
        info_path,
        dataclasses.replace(info, depth_width=width, depth_height=height, depth_intrinsics=depth),
    )
    return info_path


def test_sens_scan_whose_info_file_disagrees_with_the_depth_images_is_refused(tmp_path, hand):
    scan_dir = tmp_path / "scene0002_00"
    scan_dir.mkdir()
    hand.write_hand_sens(scan_dir / "scene0002_00.sens")
    export_sens(scan_dir / "scene0002_00.sens", tmp_path / "x" / "scene0002_00")
    (scan_dir / "scene0002_00.txt").write_bytes(
        (tmp_path / "x" / "scene0002_00" / "scene0002_00.txt").read_bytes()
    )
    info_path = _info_with_depth_size(scan_dir, 12, 6)
    scan = Scan(scan_dir)
    assert scan.source == "sens"
    with pytest.raises(FormatError) as e:
        _ = scan.depth_intrinsics
    assert e.value.path == info_path and e.value.field == "depthWidth/depthHeight"
    assert e.value.found == "12x6" and "12x8" in e.value.expected
