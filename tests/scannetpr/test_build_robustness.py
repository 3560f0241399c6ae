"""Bad input is reported and loses nothing else; kill -9 half-way then re-run = same bytes."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from cgisnet.io.manifest import Manifest
from cgisnet.scannetpr import BuildConfig, run_build


def test_bad_scans_and_frames_are_reported_and_the_rest_is_built(mini_world, tmp_path, checks):
    from cgisnet.scannet import write_matrix_txt

    root = tmp_path / "world"
    shutil.copytree(mini_world, root)
    scans = root / "scans"
    (scans / "scene0000_00" / "scene0000_00_vh_clean.ply").unlink()  # no mesh
    write_matrix_txt(scans / "scene0000_01" / "pose" / "15.txt", np.full((4, 4), -np.inf))
    (scans / "scene0001_00" / "depth" / "30.png").write_bytes(b"\x89PNG\r\n\x1a\n broken")
    depth45 = scans / "scene0002_00" / "depth" / "45.png"
    from PIL import Image

    Image.fromarray(np.zeros((60, 80), np.uint16)).save(depth45)  # no depth: empty crop
    nothing = scans / "scene0003_00"  # a mesh but no frames at all
    nothing.mkdir()
    shutil.copy(
        scans / "scene0001_00" / "scene0001_00_vh_clean.ply", nothing / "scene0003_00_vh_clean.ply"
    )

    out = tmp_path / "out"
    report = run_build(root, out, BuildConfig(), progress=False)
    assert report.complete
    manifest = Manifest.read(out).doc
    summary = manifest["summary"]
    failed = summary["scans_failed"]
    assert set(failed) == {"scene0000_00", "scene0003_00"}
    assert "reconstruction" in failed["scene0000_00"] and "vh_clean.ply" in failed["scene0000_00"]
    assert "no poses" in failed["scene0003_00"]
    assert manifest["splits"]["unsplit"] == ["scene0003_00"]
    skipped = summary["frames_skipped"]
    assert skipped["invalid_pose"] == 1 and skipped["corrupt_frame"] == 1
    assert skipped["empty_crop"] == 1

    def candidate(scan, frame):
        record = checks.load(out, manifest["scans"][scan]["record"])
        return next(c for c in record["candidates"] if c["frame"] == frame)

    assert candidate("scene0000_01", 15)["reason"] == "invalid_pose"
    corrupt = candidate("scene0001_00", 30)
    assert corrupt["reason"] == "corrupt_frame" and "30.png" in corrupt["detail"]
    assert candidate("scene0002_00", 45)["reason"] == "empty_crop"
    # Everything else was built and follows the rules.
    built = {k["scan"] for k in manifest["keyframes"]}
    assert built == {"scene0000_01", "scene0001_00", "scene0002_00"}
    assert all(
        k["frame"] not in (15,) for k in manifest["keyframes"] if k["scan"] == "scene0000_01"
    )
    checks.check_centroids(out, manifest)
    checks.check_keyframe_rule(out, manifest)
    checks.check_ground_truth(out, manifest)
    # Re-running keeps the failures recorded and does nothing.
    assert run_build(root, out, BuildConfig(), progress=False).nothing_to_do


def _markers(out):
    return len(list((out / "scans").glob("*/keyframes.json"))) if (out / "scans").is_dir() else 0


@pytest.mark.slow
def test_kill_9_half_way_then_rerun_is_byte_identical(mini_world, tmp_path, checks):
    args = ["--scans", str(mini_world), "--set", "frame_step=1", "--no-progress"]
    clean = tmp_path / "clean"
    subprocess.run(
        [sys.executable, "-m", "cgisnet", "build", *args, "--out", str(clean)],
        check=True,
        capture_output=True,
    )
    killed = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, "-m", "cgisnet", "build", *args, "--out", str(killed)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 60
    while _markers(killed) < 1 and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.005)
    time.sleep(0.05)  # land inside the next scan
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done_at_kill = _markers(killed)
    assert proc.returncode == -signal.SIGKILL and 1 <= done_at_kill < 4
    assert not (killed / "manifest.json").exists()
    rerun = subprocess.run(
        [sys.executable, "-m", "cgisnet", "build", *args, "--out", str(killed)],
        check=True,
        capture_output=True,
        text=True,
    )
    assert f"built {4 - done_at_kill} scan(s)" in rerun.stdout
    assert checks.tree_bytes(killed) == checks.tree_bytes(clean)
    again = subprocess.run(
        [sys.executable, "-m", "cgisnet", "build", *args, "--out", str(killed)],
        check=True,
        capture_output=True,
        text=True,
    )
    assert "nothing to do" in again.stdout
