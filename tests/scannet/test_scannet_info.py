"""The scan info file `<scan>.txt` and the split lists, on hand-written text."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cgisnet.io.errors import FormatError
from cgisnet.scannet import (
    SPLITS,
    find_split_files,
    read_info,
    read_split,
    scene_id_of,
    split_file_name,
    write_info,
    write_split,
)

# A real ScanNet info file's layout (values shortened).
INFO_TXT = """axisAlignment = 0.945519 0.325568 0.000000 -5.384390 -0.325568 0.945519 0.000000 -2.871780 0.000000 0.000000 1.000000 -0.064350 0.000000 0.000000 0.000000 1.000000\x20
colorHeight = 968
colorToDepthExtrinsics = 0.999973 0.006791 0.002776 -0.037886 -0.006767 0.999872 -0.014498 -0.003410 -0.002874 0.014479 0.999891 -0.021504 -0.000000 0.000000 -0.000000 1.000000
colorWidth = 1296
depthHeight = 480
depthWidth = 640
fx_color = 1170.187988
fx_depth = 571.623718
fy_color = 1170.187988
fy_depth = 571.623718
mx_color = 647.750000
mx_depth = 319.500000
my_color = 483.750000
my_depth = 239.500000
numColorFrames = 5578
numDepthFrames = 5578
numIMUMeasurements = 11834
sceneType = Living room / Lounge
"""


def test_read_real_layout(tmp_path):
    path = tmp_path / "scene0000_00.txt"
    path.write_text(INFO_TXT)
    info = read_info(path)
    assert (info.color_width, info.color_height, info.depth_width, info.depth_height) == (
        1296,
        968,
        640,
        480,
    )
    assert info.color_intrinsics.fx == 1170.187988 and info.color_intrinsics.cy == 483.75
    assert info.depth_intrinsics.cx == 319.5 and info.depth_intrinsics.width == 640
    assert info.axis_alignment[0, 3] == -5.38439 and info.axis_alignment.shape == (4, 4)
    assert info.color_to_depth[2, 3] == -0.021504
    assert (info.num_color_frames, info.num_depth_frames, info.num_imu_measurements) == (
        5578,
        5578,
        11834,
    )
    assert info.scene_type == "Living room / Lounge"


def test_optional_keys(tmp_path):
    text = "".join(
        line + "\n"
        for line in INFO_TXT.splitlines()
        if not line.startswith(("axisAlignment", "sceneType", "numIMU"))
    )
    (tmp_path / "i.txt").write_text(text)
    info = read_info(tmp_path / "i.txt")  # ScanNet test scans have no axisAlignment
    np.testing.assert_array_equal(info.axis_alignment, np.eye(4))
    assert info.scene_type == "" and info.num_imu_measurements == 0


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (lambda t: t.replace("fx_depth = 571.623718\n", ""), "fx_depth"),
        (lambda t: t.replace("depthWidth = 640", "depthWidth = wide"), "depthWidth"),
        (lambda t: t.replace("colorHeight = 968\n", ""), "colorHeight"),
        (lambda t: t.replace("axisAlignment = 0.945519 ", "axisAlignment = "), "axisAlignment"),
        (lambda t: t.replace("fy_color = 1170.187988", "fy_color = -3"), "fy_color"),
        (lambda t: t + "this line has no equals sign\n", "line 19"),
    ],
)
def test_malformed_info(tmp_path, edit, field):
    path = tmp_path / "bad.txt"
    path.write_text(edit(INFO_TXT))
    with pytest.raises(FormatError) as e:
        read_info(path)
    assert e.value.field == field and "bad.txt" in str(e.value)


def test_write_info_round_trip_and_order(tmp_path):
    (tmp_path / "a.txt").write_text(INFO_TXT)
    info = read_info(tmp_path / "a.txt")
    info = dataclasses.replace(info, extra={"customKey": "kept"})
    write_info(tmp_path / "out" / "b.txt", info)
    lines = (tmp_path / "out" / "b.txt").read_text().splitlines()
    keys = [line.split(" = ")[0] for line in lines]
    assert keys == sorted(keys)
    # The official CGiS-Net parser takes, in file order, the lines whose key contains "depth".
    assert [k for k in keys if "depth" in k] == [
        "depthHeight",
        "depthWidth",
        "fx_depth",
        "fy_depth",
        "mx_depth",
        "my_depth",
    ]
    back = read_info(tmp_path / "out" / "b.txt")
    assert (
        back.color_intrinsics == info.color_intrinsics
        and back.depth_intrinsics == info.depth_intrinsics
    )
    np.testing.assert_array_equal(back.axis_alignment, info.axis_alignment)
    np.testing.assert_array_equal(back.color_to_depth, info.color_to_depth)
    assert back.scene_type == info.scene_type and back.extra == {"customKey": "kept"}
    assert back.num_imu_measurements == 11834


def test_split_files(tmp_path):
    assert split_file_name("val") == "scannetv2_val.txt" and SPLITS == ("train", "val", "test")
    with pytest.raises(ValueError):
        split_file_name("holdout")
    bench = tmp_path / "Tasks" / "Benchmark"
    bench.mkdir(parents=True)
    (bench / "scannetv2_train.txt").write_text("scene0000_00\nscene0000_01\n\n  scene0001_00  \n")
    (tmp_path / "scannetv2_val.txt").write_text("scene0002_00\n")
    found = find_split_files(tmp_path)
    assert found == {"train": bench / "scannetv2_train.txt", "val": tmp_path / "scannetv2_val.txt"}
    assert read_split(found["train"]) == ["scene0000_00", "scene0000_01", "scene0001_00"]
    write_split(
        tmp_path / "tools" / "Tasks" / "Benchmark" / "scannetv2_test.txt",
        ["scene0707_00", "scene0708_00"],
    )
    assert (
        tmp_path / "tools/Tasks/Benchmark/scannetv2_test.txt"
    ).read_text() == "scene0707_00\nscene0708_00\n"
    assert read_split(find_split_files(tmp_path)["test"]) == ["scene0707_00", "scene0708_00"]
    (tmp_path / "bad.txt").write_text("scene0000_00 scene0000_01\n")
    with pytest.raises(FormatError, match="line 1"):
        read_split(tmp_path / "bad.txt")


@pytest.mark.parametrize(
    ("scan", "scene"),
    [
        ("scene0123_01", "scene0123"),
        ("scene0000_00", "scene0000"),
        ("hololens-office_00", "hololens-office"),
        ("synth0004_12", "synth0004"),
        ("office", "office"),
        ("run_1", "run_1"),
        ("scene0123", "scene0123"),
    ],
)
def test_scene_id_of(scan, scene):
    assert scene_id_of(scan) == scene
