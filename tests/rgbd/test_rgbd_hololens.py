"""The real HoloLens office sequence (../shared/data/hololens-office) imports into a plausible scan."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from cgisnet import scannet
from cgisnet.geometry import Intrinsics, invert_pose, project_points, transform_points
from cgisnet.rgbd import FusionConfig, ImportConfig, import_rgbd

pytestmark = pytest.mark.slow  # real data, imported in full

FRAME_STEP = 4  # 94 of the 373 frames, to keep the test fast


@pytest.fixture(scope="module")
def imported(hololens_office, tmp_path_factory):
    out = tmp_path_factory.mktemp("hololens")
    config = ImportConfig(frame_step=FRAME_STEP, fusion=FusionConfig(pixel_stride=2))
    summary = import_rgbd(hololens_office, out, config, progress=False)
    return summary, scannet.Scan(summary.scan_dir)


def source_names(root):
    return sorted(p.stem for p in (root / "images").glob("*.jpg"))[::FRAME_STEP]


def test_all_frames_imported(imported, hololens_office):
    summary, scan = imported
    n = len(source_names(hololens_office))
    assert summary.frames_imported == n == 94 and summary.frames_skipped == 0
    assert scan.scan_id == "hololens-office_00" and scan.scene_id == "hololens-office"
    assert scan.frame_ids() == list(range(n))
    assert scan.info.num_depth_frames == n
    record = json.loads((summary.scan_dir / "import.json").read_text())
    assert [f["source"] for f in record["frames"]] == source_names(hololens_office)
    assert record["layout"] == "images-depth-poses"


def test_frames_round_trip(imported, hololens_office):
    summary, scan = imported
    names = source_names(hololens_office)
    poses_all = np.loadtxt(hololens_office / "poses.txt").reshape(-1, 4, 4)[::FRAME_STEP]
    ids, poses = scan.poses()
    np.testing.assert_array_equal(ids, np.arange(len(names)))
    np.testing.assert_array_equal(poses, poses_all)  # text written in full precision
    for i in (0, 17, 50, len(names) - 1):
        src_jpg = hololens_office / "images" / f"{names[i]}.jpg"
        assert (summary.scan_dir / "color" / f"{i}.jpg").read_bytes() == src_jpg.read_bytes()
        frame = scan.frame(i)
        assert frame.valid
        np.testing.assert_array_equal(frame.color, np.asarray(Image.open(src_jpg).convert("RGB")))
        depth = np.asarray(Image.open(hololens_office / "depth" / f"{names[i]}.png"))
        np.testing.assert_array_equal(frame.depth_mm, depth)
    k = np.loadtxt(hololens_office / "K.txt")
    expect = Intrinsics.from_matrix(k, 540, 360)
    assert scan.depth_intrinsics == expect and scan.color_intrinsics == expect


def test_reconstruction_is_plausible(imported):
    summary, scan = imported
    recon = scan.reconstruction()
    assert recon.nyu40 is None and not scan.has_labels  # imported scans carry no labels
    assert len(recon.xyz) == summary.fused_points
    assert 50_000 < len(recon.xyz) < 2_000_000
    extent = np.sort(recon.xyz.max(0) - recon.xyz.min(0))
    # An ~8 m x 8 m office floor seen to 4 m: two horizontal axes of several metres, a storey high.
    assert 1.5 < extent[0] < 5.0 and 4.0 < extent[1] and extent[2] < 20.0
    rgb = recon.rgb.astype(np.float64)
    assert np.all(rgb.std(0) > 20)  # not a constant colour
    assert (rgb.max(1) < 20).mean() < 0.2  # mostly not black
    low = scan.reconstruction(resolution="low")
    assert 0 < len(low.xyz) < len(recon.xyz) / 2


def test_reconstruction_agrees_with_the_depth_maps(imported):
    """Fused points seen from an imported frame lie on or behind its depth surface, not in the
    free space in front of it (which is where unconfirmed depth noise would float)."""
    _, scan = imported
    recon = scan.reconstruction()
    intr = scan.depth_intrinsics
    fractions = []
    for i in (0, 30, 60, 90):
        frame = scan.frame(i)
        cam = transform_points(invert_pose(frame.pose), recon.xyz)
        u, v, z = project_points(cam, intr)
        with np.errstate(invalid="ignore"):
            ui, vi = np.rint(u), np.rint(v)
            inside = (z > 0.2) & (ui >= 0) & (ui < intr.width) & (vi >= 0) & (vi < intr.height)
        d = frame.depth_m[vi[inside].astype(int), ui[inside].astype(int)]
        seen = d > 0
        assert seen.sum() > 5000
        fractions.append(np.mean(z[inside][seen] < d[seen] - 0.1))
    # The depth maps were rendered from a mesh that misses a few objects, hence not exactly zero.
    assert max(fractions) < 0.05 and np.mean(fractions) < 0.02, fractions


def test_rerun_is_a_no_op(imported, hololens_office):
    summary, _ = imported
    again = import_rgbd(
        hololens_office,
        summary.scan_dir.parent,
        ImportConfig(frame_step=FRAME_STEP),
        progress=False,
    )
    assert again.already_done and again.fused_points == summary.fused_points
