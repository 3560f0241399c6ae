"""The .sens reader against files written field by field with struct.pack, and the writer."""

from __future__ import annotations

import io
import struct
import zlib

import numpy as np
import pytest
from PIL import Image

from cgisnet.geometry import Intrinsics
from cgisnet.io.errors import FormatError
from cgisnet.scannet import SensHeader, SensReader, write_sens


def test_header_fields(hand_sens, hand):
    r = SensReader(hand_sens.path)
    h = r.header
    assert h.version == 4
    assert h.sensor_name == "HandMadeSensor"
    assert (h.color_width, h.color_height, h.depth_width, h.depth_height) == (
        hand.COLOR_W, hand.COLOR_H, hand.DEPTH_W, hand.DEPTH_H,
    )  # fmt: skip
    assert h.color_compression == 2 and h.depth_compression == 1
    assert h.depth_shift == 1000.0
    assert h.num_frames == len(r) == 4
    np.testing.assert_array_equal(h.intrinsic_color, hand.K_COLOR)
    np.testing.assert_array_equal(h.intrinsic_depth, hand.K_DEPTH)
    np.testing.assert_array_equal(h.extrinsic_color, np.eye(4))
    assert h.color_intrinsics.fx == 30.0 and h.depth_intrinsics.cy == 3.5


def test_streamed_frames_match_what_was_packed(hand_sens):
    frames = list(SensReader(hand_sens.path))
    assert [f.index for f in frames] == [0, 1, 2, 3]
    header = SensReader(hand_sens.path).header
    for k, f in enumerate(frames):
        np.testing.assert_array_equal(f.pose, hand_sens.poses[k])
        assert (f.color_timestamp, f.depth_timestamp) == (1000 * k + 1, 1000 * k + 2)
        assert f.color_bytes == hand_sens.color_jpegs[k]
        np.testing.assert_array_equal(f.depth(header), hand_sens.depths[k])
        color = f.color(header)
        assert color.shape == hand_sens.colors[k].shape and color.dtype == np.uint8
        diff = np.abs(color.astype(int) - hand_sens.colors[k].astype(int))
        assert diff.mean() < 3 and diff.max() < 25


def test_poses_without_images_and_random_access(hand_sens):
    r = SensReader(hand_sens.path)
    poses = r.poses()
    assert poses.shape == (4, 4, 4) and poses.dtype == np.float64
    for k in range(4):
        np.testing.assert_array_equal(poses[k], hand_sens.poses[k])
    assert np.all(np.isneginf(poses[2]))  # lost tracking, kept as is
    # Random access on a fresh reader (offset table built by seeking), then out of order.
    r2 = SensReader(hand_sens.path)
    for k in (3, 0, 2, 1):
        f = r2.frame(k)
        assert f.index == k and f.color_bytes == hand_sens.color_jpegs[k]
        np.testing.assert_array_equal(f.depth(r2.header), hand_sens.depths[k])
    with pytest.raises(IndexError):
        r2.frame(4)
    ts = r2.timestamps()
    np.testing.assert_array_equal(ts[:, 0], [1, 1001, 2001, 3001])


def test_iter_frames_with_step(hand_sens):
    r = SensReader(hand_sens.path)
    assert [f.index for f in r.iter_frames(1, 2)] == [1, 3]
    assert [f.index for f in r.iter_frames(0, 3)] == [0, 3]
    assert list(r.iter_frames(7, 1)) == []


def test_file_ending_right_after_the_last_frame_is_fine(tmp_path, hand):
    layout = hand.write_hand_sens(tmp_path / "a.sens", num_frames=2, imu_block=False)
    assert layout.path.stat().st_size == layout.end_of_frames
    r = SensReader(layout.path)
    assert [f.index for f in r] == [0, 1]
    assert r.poses().shape == (2, 4, 4)


def _cut(path, size):
    data = path.read_bytes()[:size]
    path.write_bytes(data)


@pytest.mark.parametrize("cut", [3, 10, 200, 300])
def test_truncated_header(tmp_path, hand, cut):
    layout = hand.write_hand_sens(tmp_path / "t.sens", num_frames=2)
    _cut(layout.path, cut)
    with pytest.raises(FormatError) as e:
        SensReader(layout.path)
    assert "header" in e.value.field and str(layout.path) in str(e.value)


def test_truncated_in_a_frame_record_header(tmp_path, hand):
    layout = hand.write_hand_sens(tmp_path / "t.sens")
    _cut(layout.path, layout.frame_offsets[2] + 50)
    r = SensReader(layout.path)
    it = iter(r)
    assert next(it).index == 0 and next(it).index == 1
    with pytest.raises(FormatError) as e:
        next(it)
    assert e.value.field == "frame 2 record header"
    with pytest.raises(FormatError, match="frame 2"):
        SensReader(layout.path).poses()
    assert SensReader(layout.path).frame(1).index == 1
    with pytest.raises(FormatError, match="frame 2"):
        SensReader(layout.path).frame(3)


def test_truncated_in_colour_bytes(tmp_path, hand):
    layout = hand.write_hand_sens(tmp_path / "t.sens")
    _cut(layout.path, layout.frame_offsets[1] + 96 + layout.color_sizes[1] // 2)
    with pytest.raises(FormatError) as e:
        list(SensReader(layout.path))
    assert e.value.field == "frame 1 colour bytes"
    assert "truncated" in str(e.value)
    with pytest.raises(FormatError, match="frame 1 colour bytes"):
        SensReader(layout.path).poses()  # seeking alone notices the missing bytes


def test_truncated_in_depth_bytes_of_the_last_frame(tmp_path, hand):
    layout = hand.write_hand_sens(tmp_path / "t.sens")
    _cut(layout.path, layout.end_of_frames - 3)
    r = SensReader(layout.path)
    assert r.frame(2).index == 2
    with pytest.raises(FormatError) as e:
        r.frame(3)
    assert e.value.field == "frame 3 depth bytes"


def test_corrupt_zlib_names_the_frame(tmp_path, hand):
    layout = hand.write_hand_sens(tmp_path / "z.sens", depth_override={1: b"this is not zlib data"})
    r = SensReader(layout.path)
    np.testing.assert_array_equal(r.frame(0).depth(r.header), layout.depths[0])
    with pytest.raises(FormatError) as e:
        r.frame(1).depth(r.header)
    assert e.value.field == "frame 1 depth" and "zlib" in e.value.expected
    assert str(layout.path) in str(e.value)
    assert r.frame(2).index == 2  # the record itself is intact: later frames still read


def test_wrong_decompressed_depth_size(tmp_path, hand):
    short = zlib.compress(b"\x00\x01" * (hand.DEPTH_W * hand.DEPTH_H - 1))
    layout = hand.write_hand_sens(tmp_path / "s.sens", depth_override={0: short})
    r = SensReader(layout.path)
    with pytest.raises(FormatError, match="frame 0 depth"):
        r.frame(0).depth(r.header)


def test_corrupt_jpeg_names_the_frame(tmp_path, hand):
    layout = hand.write_hand_sens(tmp_path / "j.sens", color_override={3: b"\xff\xd8garbage"})
    r = SensReader(layout.path)
    with pytest.raises(FormatError) as e:
        r.frame(3).color(r.header)
    assert e.value.field == "frame 3 colour"


def test_wrong_version(tmp_path, hand):
    layout = hand.write_hand_sens(tmp_path / "v.sens", version=3)
    with pytest.raises(FormatError, match="version"):
        SensReader(layout.path)


def test_write_sens_round_trip(tmp_path, hand):
    color_cam = Intrinsics(30.0, 31.0, 11.5, 7.5, hand.COLOR_W, hand.COLOR_H)
    depth_cam = Intrinsics(15.0, 15.5, 5.5, 3.5, hand.DEPTH_W, hand.DEPTH_H)
    header = SensHeader.from_intrinsics(color_cam, depth_cam, sensor_name="writer-test")
    poses = [hand.pose_of(k) for k in range(3)]
    poses[1] = np.full((4, 4), -np.inf)
    # A generator: the writer must stream, not need a list.
    frames = ((poses[k], hand.smooth_color(k), hand.depth_image(k)) for k in range(3))
    path = tmp_path / "out" / "w.sens"
    assert write_sens(path, header, frames, jpeg_quality=95) == 3
    # Check the bytes with plain struct first, independently of SensReader.
    data = path.read_bytes()
    assert struct.unpack_from("<I", data, 0)[0] == 4
    name_len = struct.unpack_from("<Q", data, 4)[0]
    assert data[12 : 12 + name_len] == b"writer-test"
    tail = struct.unpack_from("<ii4IfQ", data, 12 + name_len + 256)
    assert tail == (2, 1, hand.COLOR_W, hand.COLOR_H, hand.DEPTH_W, hand.DEPTH_H, 1000.0, 3)
    assert struct.unpack_from("<Q", data, len(data) - 8)[0] == 0  # empty IMU block
    first = 12 + name_len + 256 + 36
    values = struct.unpack_from("<16f4Q", data, first)
    np.testing.assert_allclose(np.reshape(values[:16], (4, 4)), poses[0], atol=1e-7)
    jpeg = data[first + 96 : first + 96 + values[18]]
    assert np.asarray(Image.open(io.BytesIO(jpeg))).shape == (hand.COLOR_H, hand.COLOR_W, 3)
    # Then the reader.
    r = SensReader(path)
    assert r.header.sensor_name == "writer-test" and len(r) == 3
    np.testing.assert_array_equal(r.header.intrinsic_color, color_cam.matrix4.astype(np.float32))
    for k, f in enumerate(r):
        np.testing.assert_array_equal(f.pose, poses[k].astype(np.float32).astype(np.float64))
        np.testing.assert_array_equal(f.depth(r.header), hand.depth_image(k))
        diff = np.abs(f.color(r.header).astype(int) - hand.smooth_color(k).astype(int))
        assert diff.mean() < 3
        assert f.color_timestamp == f.depth_timestamp == round(k * 1e6 / 30)
    # Copying SensFrames keeps the bytes and timestamps.
    copy = tmp_path / "copy.sens"
    write_sens(copy, r.header, SensReader(path))
    assert copy.read_bytes() == path.read_bytes()


def test_write_sens_rejects_wrong_image_shapes(tmp_path, hand):
    header = SensHeader.from_intrinsics(
        Intrinsics(30, 30, 12, 8, hand.COLOR_W, hand.COLOR_H),
        Intrinsics(15, 15, 6, 4, hand.DEPTH_W, hand.DEPTH_H),
    )
    bad = [(np.eye(4), hand.smooth_color(0)[:-1], hand.depth_image(0))]
    with pytest.raises(ValueError, match="colour"):
        write_sens(tmp_path / "bad.sens", header, bad)
    assert not (tmp_path / "bad.sens").exists()  # atomic: nothing left behind
    assert list(tmp_path.iterdir()) == []
