"""A `.sens` whose frame count disagrees with its bytes: refused, naming the file and the count."""

from __future__ import annotations

import struct
import time

import numpy as np
import pytest

from cgisnet.io.errors import FormatError
from cgisnet.scannet import Scan, SensReader, export_sens

IMU_RECORD_BYTES = 128  # 5 × vec3d + uint64 timestamp (ScanNet's sensorData.h)


def _set_count(layout, count: int) -> None:
    """Overwrite the header's frame count (the uint64 just before the first frame record)."""
    data = bytearray(layout.path.read_bytes())
    at = layout.frame_offsets[0] - 8
    data[at : at + 8] = struct.pack("<Q", count)
    layout.path.write_bytes(bytes(data))


@pytest.mark.parametrize("count", [10**8, 2**40, 2**63, 2**64 - 1, 5])
def test_count_beyond_the_file_size_is_refused_at_once(tmp_path, hand, count):
    layout = hand.write_hand_sens(tmp_path / "big.sens")
    _set_count(layout, count)
    start = time.perf_counter()
    with pytest.raises(FormatError) as e:
        SensReader(layout.path).poses()
    assert time.perf_counter() - start < 5.0  # a count of 10**8 used to take 27 s and 4.7 GB
    assert e.value.path == layout.path and e.value.field == "num_frames"
    assert str(count) in str(e.value) and str(layout.path) in str(e.value)


def test_count_beyond_the_file_size_is_refused_by_the_constructor(tmp_path, hand):
    layout = hand.write_hand_sens(tmp_path / "big.sens")
    _set_count(layout, 10**8)
    with pytest.raises(FormatError, match="num_frames"):
        SensReader(layout.path)


@pytest.mark.parametrize("imu_block", [True, False])
def test_count_smaller_than_the_frames_present_is_refused(tmp_path, hand, imu_block):
    layout = hand.write_hand_sens(tmp_path / "few.sens", num_frames=4, imu_block=imu_block)
    _set_count(layout, 2)
    with pytest.raises(FormatError) as e:
        SensReader(layout.path).poses()
    assert e.value.field == "num_frames" and e.value.path == layout.path
    assert "2 more frame records" in e.value.found
    with pytest.raises(FormatError, match="num_frames"):
        list(SensReader(layout.path))  # streaming notices it too, at the last declared frame


def test_count_zero_with_frames_present_is_refused(tmp_path, hand):
    layout = hand.write_hand_sens(tmp_path / "zero.sens", num_frames=3)
    _set_count(layout, 0)
    with pytest.raises(FormatError, match="num_frames"):
        SensReader(layout.path)


def test_imu_records_after_the_frames_are_accepted(tmp_path, hand):
    layout = hand.write_hand_sens(tmp_path / "imu.sens", num_frames=3, imu_block=False)
    with open(layout.path, "ab") as f:
        f.write(struct.pack("<Q", 2) + bytes(2 * IMU_RECORD_BYTES))
    r = SensReader(layout.path)
    assert len(r.poses()) == 3 and [f.index for f in r] == [0, 1, 2]


def test_garbage_after_the_imu_block_is_refused(tmp_path, hand):
    layout = hand.write_hand_sens(tmp_path / "tail.sens", num_frames=3)
    with open(layout.path, "ab") as f:
        f.write(b"unexpected")
    with pytest.raises(FormatError) as e:
        SensReader(layout.path).poses()
    assert e.value.field == "num_frames" and "18 more bytes" in e.value.found


def test_miscounted_sens_fails_the_scan_and_the_export_naming_the_file(tmp_path, hand):
    scan_dir = tmp_path / "scene0001_00"
    scan_dir.mkdir()
    layout = hand.write_hand_sens(scan_dir / "scene0001_00.sens")
    _set_count(layout, 3)
    with pytest.raises(FormatError, match=r"scene0001_00\.sens: num_frames"):
        Scan(scan_dir).poses()
    out = tmp_path / "out" / "scene0001_00"
    with pytest.raises(FormatError, match="num_frames"):
        export_sens(layout.path, out)
    assert not (out / "pose").exists()  # refused before any frame was written


def test_frame_bodies_too_large_for_the_file_still_name_the_file(tmp_path, hand):
    layout = hand.write_hand_sens(tmp_path / "sizes.sens", num_frames=2)
    data = bytearray(layout.path.read_bytes())
    at = layout.frame_offsets[1] + 64 + 16  # frame 1's colour byte count
    data[at : at + 8] = struct.pack("<Q", 2**63)
    layout.path.write_bytes(bytes(data))
    with pytest.raises(FormatError) as e:
        SensReader(layout.path).poses()
    assert e.value.field == "frame 1 colour bytes" and e.value.path == layout.path
    np.testing.assert_array_equal(SensReader(layout.path).frame(0).pose, layout.poses[0])
