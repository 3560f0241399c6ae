"""Layout detection and the per-layout readers (file lists, poses, association, errors)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cgisnet.io.errors import FormatError
from cgisnet.rgbd.layouts import detect_layout, open_sequence
from cgisnet.rgbd.tum import associate_one_to_one, nearest, poses_from_tum


def test_detects_each_layout(tmp_path, box_sequence):
    assert (
        detect_layout(box_sequence.write_images_depth_poses(tmp_path / "a")) == "images-depth-poses"
    )
    assert detect_layout(box_sequence.write_7scenes(tmp_path / "b")) == "7scenes"
    assert detect_layout(box_sequence.write_tum(tmp_path / "c")) == "tum"
    assert detect_layout(box_sequence.write_scannet_export(tmp_path / "d")) == "scannet"


def test_unknown_layout_error_lists_what_was_looked_for(tmp_path):
    (tmp_path / "notes.md").write_text("nothing here")
    with pytest.raises(FormatError) as err:
        detect_layout(tmp_path)
    msg = str(err.value)
    for expected in (
        "poses.txt",
        "rgb.txt",
        "frame-XXXXXX.color",
        "color/ depth/ pose/",
        "notes.md",
    ):
        assert expected in msg
    with pytest.raises(FormatError, match="tum"):
        open_sequence(tmp_path, layout="tum")


def test_images_depth_poses_reader(tmp_path, box_sequence):
    root = box_sequence.write_images_depth_poses(tmp_path / "seq")
    seq = open_sequence(root)
    assert seq.layout == "images-depth-poses"
    assert [f.name for f in seq.frames] == ["00003", "00005", "00007", "00009", "00011", "00013"]
    for f, truth in zip(seq.frames, box_sequence.frames, strict=True):
        assert f.problem is None
        np.testing.assert_allclose(f.pose, truth.pose, rtol=0, atol=1e-15)
        assert f.depth_path.name == f.color_path.stem + ".png"
    np.testing.assert_allclose(seq.depth_camera.k, box_sequence.intr.matrix)


def test_pose_count_mismatch_names_files_and_counts(tmp_path, box_sequence):
    root = box_sequence.write_images_depth_poses(tmp_path / "seq")
    lines = (root / "poses.txt").read_text().splitlines()
    (root / "poses.txt").write_text("\n".join(lines[:-2]) + "\n")
    with pytest.raises(FormatError) as err:
        open_sequence(root)
    msg = str(err.value)
    assert "poses.txt" in msg and "6 images" in msg and "4 pose lines" in msg


def test_bad_pose_line_and_missing_depth_become_frame_problems(tmp_path, box_sequence):
    root = box_sequence.write_images_depth_poses(tmp_path / "seq")
    lines = (root / "poses.txt").read_text().splitlines()
    lines[1] = "1 0 0 0 0 1 0"  # 7 numbers
    lines[2] = "1 0 0 x " * 4
    (root / "poses.txt").write_text("\n".join(lines) + "\n")
    (root / "depth" / "00011.png").unlink()
    problems = {f.name: f.problem for f in open_sequence(root).frames}
    assert problems["00003"] is None
    assert problems["00005"][0] == "unreadable pose" and "line 2" in problems["00005"][1]
    assert problems["00007"][0] == "unreadable pose" and "line 3" in problems["00007"][1]
    assert problems["00011"][0] == "missing depth"


def test_missing_k_is_a_format_error(tmp_path, box_sequence):
    root = box_sequence.write_images_depth_poses(tmp_path / "seq")
    (root / "K.txt").write_text("1 2 3\n")
    with pytest.raises(FormatError, match=r"K\.txt"):
        open_sequence(root)
    (root / "K.txt").unlink()
    with pytest.raises(FormatError, match=r"K\.txt"):
        open_sequence(root)


def test_seven_scenes_reader_orders_sequences(tmp_path, box_sequence):
    seq = open_sequence(box_sequence.write_7scenes(tmp_path / "chess"))
    names = [f.name for f in seq.frames]
    assert names == [f"seq-01/frame-{i:06d}" for i in range(3)] + [
        f"seq-02/frame-{i:06d}" for i in range(3)
    ]
    assert seq.depth_invalid_values == (65535,)
    for f, truth in zip(seq.frames, box_sequence.frames, strict=True):
        np.testing.assert_allclose(f.pose, truth.pose, atol=1e-15)


def test_tum_quaternions_match_scipy():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(50, 4)) * rng.uniform(0.5, 3.0, size=(50, 1))  # not normalised
    t = rng.normal(size=(50, 3))
    poses = poses_from_tum(t, q)
    np.testing.assert_allclose(poses[:, :3, :3], Rotation.from_quat(q).as_matrix(), atol=1e-12)
    np.testing.assert_array_equal(poses[:, :3, 3], t)
    bad = poses_from_tum(np.zeros((1, 3)), np.zeros((1, 4)))
    assert not np.all(np.isfinite(bad))


def test_tum_association_against_brute_force():
    rng = np.random.default_rng(1)
    a = np.sort(rng.uniform(0, 2, 40))
    b = np.sort(rng.uniform(0, 2, 30))
    idx, dt = nearest(b, a)
    for i, t in enumerate(a):
        j = int(np.argmin(np.abs(b - t)))
        assert dt[i] == pytest.approx(abs(b[j] - t))
        assert abs(b[idx[i]] - t) == pytest.approx(abs(b[j] - t))
    match, _ = associate_one_to_one(a, b, 0.03)
    used = match[match >= 0]
    assert len(used) == len(set(used.tolist()))  # each b at most once
    for i in np.flatnonzero(match >= 0):
        assert abs(a[i] - b[match[i]]) <= 0.03
        rivals = np.flatnonzero(idx == match[i])
        assert abs(a[i] - b[match[i]]) <= np.min(np.abs(a[rivals] - b[match[i]])) + 1e-15
    for i in np.flatnonzero(match < 0):  # unmatched: too far, or its nearest b went to a closer a
        assert dt[i] > 0.03 or np.any((match == idx[i]) & (np.arange(len(a)) != i))


def test_tum_reader(tmp_path, box_sequence):
    seq = open_sequence(box_sequence.write_tum(tmp_path / "fr1"))
    assert seq.depth_units_per_m == 5000.0
    assert len(seq.frames) == 7
    ok = [f for f in seq.frames if f.problem is None]
    assert len(ok) == 6
    assert seq.frames[-1].problem[0] == "no depth match"
    for f, truth in zip(ok, box_sequence.frames, strict=True):
        np.testing.assert_allclose(f.pose, truth.pose, atol=1e-8)
        assert abs(float(f.depth_path.stem) - f.timestamp_s - 0.004) < 1e-5
