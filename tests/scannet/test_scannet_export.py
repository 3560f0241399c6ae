"""The SensReader export layout: hand-written files read back, writers checked with Pillow/numpy."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from cgisnet.geometry import Intrinsics, is_valid_pose
from cgisnet.io.errors import FormatError
from cgisnet.scannet import (
    export_frame_ids,
    export_sens,
    read_color,
    read_depth_mm,
    read_info,
    read_intrinsics,
    read_pose,
    write_frame,
    write_intrinsics,
)

# What SensReader's save_mat_to_file (np.savetxt, fmt='%f') writes, including lost tracking.
POSE_TXT = "0.999000 -0.044700 0.000000 1.500000\n0.044700 0.999000 0.000000 -2.250000\n" \
           "0.000000 0.000000 1.000000 1.300000\n0.000000 0.000000 0.000000 1.000000\n"  # fmt: skip
INF_POSE_TXT = "-inf -inf -inf -inf\n" * 4


def test_read_hand_written_pose_files(tmp_path):
    (tmp_path / "pose").mkdir()
    (tmp_path / "pose" / "0.txt").write_text(POSE_TXT)
    (tmp_path / "pose" / "5.txt").write_text(INF_POSE_TXT)
    p = read_pose(tmp_path, 0)
    assert p.shape == (4, 4) and p.dtype == np.float64
    assert p[0, 3] == 1.5 and p[1, 0] == 0.0447
    q = read_pose(tmp_path, 5)
    assert np.all(np.isneginf(q)) and not is_valid_pose(q)


@pytest.mark.parametrize(
    "text",
    [
        "1 0 0\n0 1 0\n0 0 1\n",
        "1 0 0 0\n0 1 0 0\n0 0 1 0\n",
        "1 0 0 0\n0 x 0 0\n0 0 1 0\n0 0 0 1\n",
    ],
)
def test_malformed_pose_file(tmp_path, text):
    (tmp_path / "pose").mkdir()
    (tmp_path / "pose" / "3.txt").write_text(text)
    with pytest.raises(FormatError) as e:
        read_pose(tmp_path, 3)
    assert "3.txt" in str(e.value) and "matrix" in e.value.field


def test_sixteen_bit_depth_png_round_trips_exactly(tmp_path, hand):
    depth = hand.depth_image(3)
    assert depth.max() == 65535 and (depth > 32767).any()
    write_frame(tmp_path, 7, hand.smooth_color(0), depth, hand.pose_of(1))
    # Pillow (not our reader) sees a 16-bit greyscale PNG with these exact values.
    with Image.open(tmp_path / "depth" / "7.png") as img:
        assert img.mode.startswith("I;16")
        np.testing.assert_array_equal(np.asarray(img).astype(np.uint16), depth)
    got = read_depth_mm(tmp_path, 7)
    assert got.dtype == np.uint16
    np.testing.assert_array_equal(got, depth)
    np.testing.assert_array_equal(read_pose(tmp_path, 7), hand.pose_of(1))  # full precision
    diff = np.abs(read_color(tmp_path, 7).astype(int) - hand.smooth_color(0).astype(int))
    assert diff.mean() < 3
    assert np.loadtxt(tmp_path / "pose" / "7.txt").shape == (4, 4)  # plain text any tool reads


def test_non_finite_pose_is_written_and_read_back(tmp_path, hand):
    write_frame(tmp_path, 0, hand.smooth_color(0), hand.depth_image(0), np.full((4, 4), -np.inf))
    assert "-inf" in (tmp_path / "pose" / "0.txt").read_text()
    assert np.all(np.isneginf(read_pose(tmp_path, 0)))


def test_eight_bit_png_is_not_depth(tmp_path):
    (tmp_path / "depth").mkdir()
    Image.fromarray(np.zeros((4, 5), np.uint8)).save(tmp_path / "depth" / "0.png")
    with pytest.raises(FormatError, match="16-bit"):
        read_depth_mm(tmp_path, 0)


def test_corrupt_jpeg_and_missing_file(tmp_path):
    (tmp_path / "color").mkdir()
    (tmp_path / "color" / "2.jpg").write_bytes(b"\xff\xd8\xff\xe0 not really a jpeg")
    with pytest.raises(FormatError, match=r"2\.jpg"):
        read_color(tmp_path, 2)
    with pytest.raises(FileNotFoundError, match=r"9\.jpg"):
        read_color(tmp_path, 9)


def test_frame_ids_with_gaps_and_odd_names(tmp_path, hand):
    for i in (0, 10, 20, 30):
        write_frame(tmp_path, i, hand.smooth_color(0), hand.depth_image(0), hand.pose_of(0))
    (tmp_path / "pose" / "30.txt").unlink()  # incomplete frame: left out
    (tmp_path / "depth" / "0040.png").write_bytes(b"")  # zero-padded name: not SensReader's
    (tmp_path / "color" / "notes.txt").write_text("x")
    assert export_frame_ids(tmp_path) == [0, 10, 20]
    assert export_frame_ids(tmp_path / "missing") == []


def test_intrinsics_from_files_and_sizes_from_images(tmp_path, hand):
    write_frame(tmp_path, 4, hand.smooth_color(0), hand.depth_image(0), hand.pose_of(0))
    (tmp_path / "intrinsic").mkdir()
    # SensReader's '%f' text, written by hand.
    (tmp_path / "intrinsic" / "intrinsic_color.txt").write_text(
        "30.000000 0.000000 11.500000 0.000000\n0.000000 31.000000 7.500000 0.000000\n"
        "0.000000 0.000000 1.000000 0.000000\n0.000000 0.000000 0.000000 1.000000\n"
    )
    (tmp_path / "intrinsic" / "intrinsic_depth.txt").write_text(
        "15 0 5.5 0\n0 15.5 3.5 0\n0 0 1 0\n0 0 0 1\n"
    )
    color, depth = read_intrinsics(tmp_path)
    assert color == Intrinsics(30.0, 31.0, 11.5, 7.5, hand.COLOR_W, hand.COLOR_H)
    assert depth == Intrinsics(15.0, 15.5, 5.5, 3.5, hand.DEPTH_W, hand.DEPTH_H)
    write_intrinsics(tmp_path / "w", color, depth)
    np.testing.assert_array_equal(
        np.loadtxt(tmp_path / "w" / "intrinsic" / "intrinsic_color.txt"), color.matrix4
    )
    np.testing.assert_array_equal(
        np.loadtxt(tmp_path / "w" / "intrinsic" / "extrinsic_depth.txt"), np.eye(4)
    )


def test_bad_intrinsic_matrix(tmp_path, hand):
    write_frame(tmp_path, 0, hand.smooth_color(0), hand.depth_image(0), hand.pose_of(0))
    (tmp_path / "intrinsic").mkdir()
    (tmp_path / "intrinsic" / "intrinsic_color.txt").write_text("1 2 3\n4 5 6\n")
    (tmp_path / "intrinsic" / "intrinsic_depth.txt").write_text("0 0 0 0\n" * 4)
    with pytest.raises(FormatError, match=r"intrinsic_color\.txt"):
        read_intrinsics(tmp_path)


def test_export_sens_layout(tmp_path, hand_sens, hand):
    scan_dir = tmp_path / "exported" / "scene0007_01"
    ids = export_sens(hand_sens.path, scan_dir, frame_step=2)
    assert ids == [0, 2]
    assert sorted(p.name for p in (scan_dir / "color").iterdir()) == ["0.jpg", "2.jpg"]
    assert sorted(p.name for p in (scan_dir / "depth").iterdir()) == ["0.png", "2.png"]
    assert sorted(p.name for p in (scan_dir / "pose").iterdir()) == ["0.txt", "2.txt"]
    assert sorted(p.name for p in (scan_dir / "intrinsic").iterdir()) == [
        "extrinsic_color.txt", "extrinsic_depth.txt", "intrinsic_color.txt", "intrinsic_depth.txt",
    ]  # fmt: skip
    for k in ids:
        assert (scan_dir / "color" / f"{k}.jpg").read_bytes() == hand_sens.color_jpegs[k]  # copied
        with Image.open(scan_dir / "depth" / f"{k}.png") as img:
            np.testing.assert_array_equal(np.asarray(img).astype(np.uint16), hand_sens.depths[k])
        np.testing.assert_array_equal(
            np.loadtxt(scan_dir / "pose" / f"{k}.txt"), hand_sens.poses[k]
        )
    np.testing.assert_array_equal(
        np.loadtxt(scan_dir / "intrinsic" / "intrinsic_color.txt"), hand.K_COLOR.astype(np.float64)
    )
    info = read_info(scan_dir / "scene0007_01.txt")
    assert (info.color_width, info.depth_height, info.num_depth_frames) == (24, 8, 4)
    assert export_frame_ids(scan_dir) == [0, 2]


def test_export_sens_skips_and_counts_undecodable_frames(tmp_path, hand, caplog):
    layout = hand.write_hand_sens(tmp_path / "bad.sens", depth_override={1: b"junk"})
    ids = export_sens(layout.path, tmp_path / "bad")
    assert ids == [0, 2, 3]
    assert "frame 1" in caplog.text


def test_real_hololens_frame_round_trip(tmp_path, hololens_office):
    """A real 16-bit depth PNG and a real JPEG survive the export layout bit-exactly."""
    depth_png = sorted((hololens_office / "depth").glob("*.png"))[0]
    jpg = sorted((hololens_office / "images").glob("*.jpg"))[0]
    with Image.open(depth_png) as img:
        depth = np.asarray(img).astype(np.uint16)
    assert depth.max() > 0
    write_frame(tmp_path, 3, jpg.read_bytes(), depth, np.eye(4))
    np.testing.assert_array_equal(read_depth_mm(tmp_path, 3), depth)
    assert (tmp_path / "color" / "3.jpg").read_bytes() == jpg.read_bytes()
    with Image.open(jpg) as img:
        np.testing.assert_array_equal(read_color(tmp_path, 3), np.asarray(img.convert("RGB")))
