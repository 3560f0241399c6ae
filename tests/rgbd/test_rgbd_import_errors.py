"""Bad frames are skipped and recorded; re-runs, --overwrite, the CLI, refusals."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest
from PIL import Image

from cgisnet import scannet
from cgisnet.io.errors import FormatError
from cgisnet.rgbd import ImportConfig, import_rgbd

QUIET = ImportConfig()


def cgisnet_import_rgbd(argv: list[str]) -> int:
    """`cgisnet import-rgbd ARGV`, as a user runs it (errors become one line and exit code 1)."""
    from cgisnet.cli import main

    return main(["import-rgbd", *argv])


def test_bad_frames_are_skipped_with_reasons(tmp_path, box_sequence):
    src = box_sequence.write_images_depth_poses(tmp_path / "office")
    lines = (src / "poses.txt").read_text().splitlines()
    lines[1] = " ".join(["-inf"] * 16)  # 00005: lost tracking
    scaled = np.eye(4) * 2.0
    scaled[3, 3] = 1.0
    lines[2] = " ".join(str(v) for v in scaled.ravel())  # 00007: not rigid
    (src / "poses.txt").write_text("\n".join(lines) + "\n")
    (src / "images" / "00009.jpg").write_bytes(b"\xff\xd8\xff not really a jpeg")
    Image.fromarray(np.zeros((10, 10), np.uint16)).save(src / "depth" / "00011.png")
    summary = import_rgbd(src, tmp_path / "out", QUIET, progress=False)
    assert summary.frames_imported == 2 and summary.frames_skipped == 4
    assert summary.skipped_by_reason == {"invalid pose": 2, "unreadable color": 1, "depth size": 1}
    record = json.loads((summary.scan_dir / "import.json").read_text())
    assert [f["source"] for f in record["frames"]] == ["00003", "00013"]
    assert {s["source"]: s["reason"] for s in record["skipped"]} == {
        "00005": "invalid pose",
        "00007": "invalid pose",
        "00009": "unreadable color",
        "00011": "depth size",
    }
    scan = scannet.Scan(summary.scan_dir)
    assert scan.frame_ids() == [0, 1]  # renumbered, skipped frames not written
    np.testing.assert_allclose(scan.pose(1), box_sequence.frames[5].pose, atol=1e-12)


def test_zero_valid_frames_is_a_clear_error(tmp_path, box_sequence):
    src = box_sequence.write_images_depth_poses(tmp_path / "office")
    n = len(box_sequence.frames)
    (src / "poses.txt").write_text("\n".join([" ".join(["nan"] * 16)] * n) + "\n")
    with pytest.raises(FormatError, match="6 invalid pose"):
        import_rgbd(src, tmp_path / "out", QUIET, progress=False)
    assert not (tmp_path / "out" / "office_00").exists()


def test_rerun_does_nothing_and_overwrite_redoes(tmp_path, box_sequence, caplog):
    src = box_sequence.write_images_depth_poses(tmp_path / "office")
    first = import_rgbd(src, tmp_path / "out", QUIET, progress=False)
    ply = first.scan_dir / "office_00_vh_clean.ply"
    stamp = ply.stat().st_mtime_ns
    with caplog.at_level(logging.INFO):
        again = import_rgbd(src, tmp_path / "out", QUIET, progress=False)
    assert again.already_done and again.fused_points == first.fused_points
    assert "already imported" in caplog.text
    assert ply.stat().st_mtime_ns == stamp
    (first.scan_dir / "color" / "99.jpg").write_bytes(b"stale")  # would corrupt a redo
    redo = import_rgbd(src, tmp_path / "out", QUIET, overwrite=True, progress=False)
    assert not redo.already_done and redo.fused_points == first.fused_points
    assert not (first.scan_dir / "color" / "99.jpg").exists()


def test_partial_import_is_redone(tmp_path, box_sequence):
    src = box_sequence.write_images_depth_poses(tmp_path / "office")
    first = import_rgbd(src, tmp_path / "out", QUIET, progress=False)
    (first.scan_dir / "import.json").unlink()  # as if killed before the marker was written
    again = import_rgbd(src, tmp_path / "out", QUIET, progress=False)
    assert not again.already_done and (first.scan_dir / "import.json").is_file()


def test_refuses_to_clear_a_foreign_folder(tmp_path, box_sequence):
    src = box_sequence.write_images_depth_poses(tmp_path / "office")
    (tmp_path / "out" / "office_00").mkdir(parents=True)
    (tmp_path / "out" / "office_00" / "thesis.tex").write_text("precious")
    with pytest.raises(FileExistsError, match=r"thesis\.tex"):
        import_rgbd(src, tmp_path / "out", QUIET, progress=False)
    assert (tmp_path / "out" / "office_00" / "thesis.tex").is_file()


def test_cli(tmp_path, box_sequence, caplog):
    src = box_sequence.write_7scenes(tmp_path / "chess")
    out = tmp_path / "out"
    argv = [str(src), "--out", str(out), "--set", "fusion.voxel_m=0.03", "--no-progress"]
    with caplog.at_level(logging.INFO):
        scan_id = ["--set", "scan_id=chess_03"]
        assert cgisnet_import_rgbd([*argv, *scan_id, "--set", "frame_step=2"]) == 0
    assert "imported chess_03 (7scenes): 3 frames (0 skipped)" in caplog.text
    record = json.loads((out / "chess_03" / "import.json").read_text())
    assert record["config"]["fusion"]["voxel_m"] == 0.03 and record["config"]["frame_step"] == 2
    caplog.clear()
    with caplog.at_level(logging.INFO):
        assert cgisnet_import_rgbd([*argv, *scan_id]) == 0
    assert "already imported" in caplog.text
    assert cgisnet_import_rgbd([str(tmp_path / "nowhere"), "--out", str(out)]) == 1
    assert cgisnet_import_rgbd([*argv, "--set", "intrinsics=[1, 2, 3]"]) == 1
