"""Importing each layout into a ScanNet-layout scan: frames round-trip, the fusion is on the walls."""

from __future__ import annotations

import dataclasses
import io
import json

import numpy as np
import pytest
from PIL import Image

from cgisnet import scannet
from cgisnet.rgbd import FusionConfig, ImportConfig, import_rgbd

QUIET = {"progress": False}  # import_rgbd keyword


def jpeg_round_trip(rgb: np.ndarray, quality: int) -> np.ndarray:
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="JPEG", quality=quality)
    return np.asarray(Image.open(io.BytesIO(buf.getvalue())).convert("RGB"))


def check_scan(scan_dir, box_sequence, expect_names, colour_exact, depth_zero=None):
    """The scan reads back through cgisnet.scannet and its reconstruction lies on the walls."""
    scan = scannet.Scan(scan_dir)
    assert scan.frame_ids() == list(range(len(expect_names)))
    truth = {name: f for name, f in expect_names.items()}
    for i, name in enumerate(expect_names):
        frame = scan.frame(i)
        src = truth[name]
        np.testing.assert_allclose(frame.pose, src.pose, atol=1e-8)
        want = src.depth_mm.copy()
        if depth_zero is not None:
            want[depth_zero] = 0
        np.testing.assert_array_equal(frame.depth_mm, want)
        if colour_exact:
            np.testing.assert_array_equal(frame.color, src.color)
        elif frame.color.shape == src.color.shape:
            # Re-encoded: exactly what a quality-95 JPEG of the source pixels decodes to.
            np.testing.assert_array_equal(frame.color, jpeg_round_trip(src.color, 95))
    recon = scan.reconstruction()
    assert recon.nyu40 is None and not scan.has_labels
    assert len(recon.xyz) > 500
    on_wall = box_sequence.on_wall(recon.xyz.astype(np.float64), tol_m=0.03)
    assert on_wall.all(), f"{(~on_wall).sum()} fused points off the walls (depth noise kept?)"
    low = scan.reconstruction(resolution="low")
    assert 0 < len(low.xyz) < len(recon.xyz)
    record = json.loads((scan_dir / "import.json").read_text())
    assert [f["source"] for f in record["frames"]] == list(expect_names)
    return scan, record


def names_of(box_sequence, names):
    return dict(zip(names, box_sequence.frames, strict=True))


def test_import_images_depth_poses_copies_jpeg(tmp_path, box_sequence):
    src = box_sequence.write_images_depth_poses(tmp_path / "office")
    summary = import_rgbd(src, tmp_path / "out", ImportConfig(), **QUIET)
    scan_dir = tmp_path / "out" / "office_00"
    assert summary.scan_dir == scan_dir and summary.frames_imported == 6
    names = [f"{3 + 2 * k:05d}" for k in range(6)]
    # Source JPEG bytes are copied: the colour round-trips exactly, bytes and pixels.
    for i, name in enumerate(names):
        assert (scan_dir / "color" / f"{i}.jpg").read_bytes() == (
            src / "images" / f"{name}.jpg"
        ).read_bytes()
    # ... and equals the decoded source JPEG (compared against copies: the fixture is shared).
    expect = {
        name: dataclasses.replace(f, color=np.asarray(Image.open(src / "images" / f"{name}.jpg")))
        for name, f in names_of(box_sequence, names).items()
    }
    scan, record = check_scan(scan_dir, box_sequence, expect, True)
    assert scan.scene_id == "office" and record["scene_id"] == "office"
    assert scan.info.num_depth_frames == 6 and scan.info.num_color_frames == 6
    assert record["layout"] == "images-depth-poses" and record["labels"] is None
    assert all(f["color_copied"] for f in record["frames"])
    assert record["summary"]["fused_points"] == summary.fused_points > 0


def test_import_png_colour_is_encoded(tmp_path, box_sequence):
    src = box_sequence.write_images_depth_poses(tmp_path / "office", colour_format="PNG")
    import_rgbd(src, tmp_path / "out", ImportConfig(scan_id="scene0007_00"), **QUIET)
    names = [f"{3 + 2 * k:05d}" for k in range(6)]
    scan, record = check_scan(
        tmp_path / "out" / "scene0007_00", box_sequence, names_of(box_sequence, names), False
    )
    assert scan.scene_id == "scene0007"
    assert not any(f["color_copied"] for f in record["frames"])


def test_import_7scenes_with_default_intrinsics(tmp_path, box_sequence):
    src = box_sequence.write_7scenes(tmp_path / "chess")
    summary = import_rgbd(src, tmp_path / "out", ImportConfig(), **QUIET)
    names = [f"seq-01/frame-{i:06d}" for i in range(3)] + [
        f"seq-02/frame-{i:06d}" for i in range(3)
    ]
    invalid = np.zeros(box_sequence.frames[0].depth_mm.shape, bool)
    invalid[::7, ::5] = True  # 65535 in the source = no depth
    scan, _ = check_scan(
        summary.scan_dir, box_sequence, names_of(box_sequence, names), False, depth_zero=invalid
    )
    # 7-Scenes' default K (640 x 480) rescaled to the 64 x 48 images.
    assert scan.depth_intrinsics.fx == pytest.approx(58.5)
    assert scan.depth_intrinsics.width == 64


def test_import_tum(tmp_path, box_sequence):
    src = box_sequence.write_tum(tmp_path / "rgbd_dataset_freiburg1_xyz")
    # The synthetic camera is not Freiburg 1's, so its intrinsics are given — for 640 x 480, the
    # importer rescales them to the 64 x 48 images.
    given = (585.0, 585.0, 320.0, 240.0, 640, 480)
    summary = import_rgbd(src, tmp_path / "out", ImportConfig(intrinsics=given), **QUIET)
    assert scannet.Scan(summary.scan_dir).depth_intrinsics == box_sequence.intr
    assert summary.frames_imported == 6
    assert summary.skipped_by_reason == {"no depth match": 1}
    names = [f"{1305031102.0 + i / 30.0:.6f}" for i in range(6)]
    _, record = check_scan(summary.scan_dir, box_sequence, names_of(box_sequence, names), False)
    assert record["skipped"][0]["reason"] == "no depth match"


def test_import_scannet_export_with_larger_colour(tmp_path, box_sequence):
    src = box_sequence.write_scannet_export(tmp_path / "scene0001_00", color_scale=2)
    scannet.write_matrix_txt(src / "pose" / "2.txt", np.full((4, 4), -np.inf))  # lost tracking
    summary = import_rgbd(src, tmp_path / "out", ImportConfig(), **QUIET)
    assert summary.scan_dir.name == "scene0001_00"  # a ScanNet name is kept as it is
    assert summary.skipped_by_reason == {"invalid pose": 1}
    kept = [0, 1, 3, 4, 5]
    expect = {str(k): box_sequence.frames[k] for k in kept}
    scan, _ = check_scan(summary.scan_dir, box_sequence, expect, False)
    assert scan.color_intrinsics.width == 128 and scan.depth_intrinsics.width == 64
    assert scan.frame(0).color.shape == (96, 128, 3)
    for i, k in enumerate(kept):  # colour JPEGs are copied as they are
        assert (summary.scan_dir / "color" / f"{i}.jpg").read_bytes() == (
            src / "color" / f"{k}.jpg"
        ).read_bytes()


@pytest.mark.parametrize("layout", ["images-depth-poses", "scannet"])
def test_fused_colours_follow_the_walls(tmp_path, box_sequence, layout):
    if layout == "scannet":  # colour at twice the depth size: colours come by projection
        src = box_sequence.write_scannet_export(tmp_path / "scene0002_00", color_scale=2)
    else:
        src = box_sequence.write_images_depth_poses(tmp_path / "office", colour_format="PNG")
    summary = import_rgbd(src, tmp_path / "out", ImportConfig(), **QUIET)
    recon = scannet.Scan(summary.scan_dir).reconstruction()
    base, unambiguous = box_sequence.wall_colour(recon.xyz.astype(np.float64), corner_m=0.05)
    assert unambiguous.mean() > 0.8
    c, b = recon.rgb[unambiguous].astype(np.float64), base[unambiguous]
    # Every wall colour is its base colour at 60 % or 100 % brightness (the checker texture), so a
    # fused colour is a multiple of the base colour in that range (mixed at checker edges).
    s = (c * b).sum(1) / (b * b).sum(1)
    assert np.all((s > 0.55) & (s < 1.05))
    residual = np.abs(c - s[:, None] * b).max(1)
    # The export's colour is a q90 JPEG (4:2:0 chroma bleeds at the sharp checker edges); the PNG
    # source is exact up to voxel mixing. A wrong colour lookup would give errors near 100.
    jpeg = layout == "scannet"
    assert np.median(residual) < 6
    assert np.percentile(residual, 95) < (20 if jpeg else 10)
    assert residual.max() < (40 if jpeg else 10)


def test_fusion_parameters_are_used(tmp_path, box_sequence):
    src = box_sequence.write_images_depth_poses(tmp_path / "office")

    # Tiny images: a pixel covers ~3 cm at 2 m, so voxels from 5 cm up are dense.
    def run(out, **fusion):
        return import_rgbd(
            src, tmp_path / out, ImportConfig(fusion=FusionConfig(**fusion)), **QUIET
        )

    fine, coarse = run("a", voxel_m=0.05), run("b", voxel_m=0.1, coarse_voxel_m=0.2)
    assert coarse.fused_points < fine.fused_points / 1.5  # a surface: ~1/voxel², less when sparse
    assert coarse.coarse_points < fine.coarse_points / 2
    # min_views=1 keeps the two depth outliers of frame 0 (0.5 m in front of the camera).
    loose = run("c", min_views=1)
    xyz = scannet.Scan(loose.scan_dir).reconstruction().xyz.astype(np.float64)
    assert (~box_sequence.on_wall(xyz, tol_m=0.03)).sum() == 2
    stepped = import_rgbd(src, tmp_path / "d", ImportConfig(frame_step=2), **QUIET)
    record = json.loads((stepped.scan_dir / "import.json").read_text())
    assert [f["source"] for f in record["frames"]] == ["00003", "00007", "00011"]
