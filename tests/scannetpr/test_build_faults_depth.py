"""A frame the builder cannot trust is skipped and says why: a depth image of another size never
stretches the camera (that frame is a corrupt frame naming the image, counted in the summary, the
others built as before); a bad pose file is named in its invalid-pose record."""

from __future__ import annotations

import numpy as np
from PIL import Image

from cgisnet.io.jsonio import read_json
from cgisnet.io.manifest import Manifest
from cgisnet.scannetpr import BuildConfig, run_build
from cgisnet.scannetpr.frames import SKIP_CORRUPT_FRAME, SKIP_INVALID_POSE
from cgisnet.scannetpr.summary import format_summary

SCAN = "scene0201_00"
CFG = BuildConfig(segmentation_frames=False, frame_step=1)
ODD = 4


def _candidates(out) -> dict[int, dict]:
    record = read_json(out / "scans" / SCAN / "keyframes.json")
    return {c["frame"]: c for c in record["candidates"]}


def test_depth_of_another_aspect_ratio_is_skipped_and_counted(tmp_path, scene):
    scan = scene.make_scan(tmp_path / "world", SCAN, seed=5, n_frames=9)
    clean = tmp_path / "clean"
    run_build(scan, clean, CFG, progress=False)
    odd = scan / "depth" / f"{ODD}.png"
    depth = np.asarray(Image.open(odd))  # 80x60: the camera's size
    Image.fromarray(np.ascontiguousarray(depth[:40])).save(odd)  # 80x40: another aspect ratio

    out = tmp_path / "out"
    report = run_build(scan, out, CFG, progress=False)
    got, want = _candidates(out), _candidates(clean)
    assert got[ODD]["reason"] == SKIP_CORRUPT_FRAME
    assert f"depth/{ODD}.png" in got[ODD]["detail"] and "80x40" in got[ODD]["detail"]
    assert sorted(got) == sorted(want)
    usable = [f for f in got if f != ODD and want[f]["reason"] != SKIP_CORRUPT_FRAME]
    assert all(got[f]["reason"] != SKIP_CORRUPT_FRAME for f in usable)
    assert all(got[f]["centroid_world"] == want[f]["centroid_world"] for f in usable)
    summary = Manifest.read(out).doc["summary"]
    assert summary["frames_skipped"][SKIP_CORRUPT_FRAME] == 1
    assert f"{SKIP_CORRUPT_FRAME} 1" in format_summary(report, out)


def test_a_bad_pose_file_is_named_in_its_frames_record(tmp_path, scene):
    scan = scene.make_scan(tmp_path / "world", SCAN, seed=5, n_frames=5)
    (scan / "pose" / "2.txt").write_text("not a pose\n")
    out = tmp_path / "out"
    run_build(scan, out, CFG, progress=False)
    got = _candidates(out)
    assert got[2]["reason"] == SKIP_INVALID_POSE and "pose/2.txt" in got[2]["detail"]
    assert all("detail" not in got[f] for f in got if f != 2)
