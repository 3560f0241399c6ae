"""The point baselines' inputs: the authors' 4,096-point geometry-only clouds (PointNetVLAD,
MinkLoc3D) and indoor DH3D's 8,192-point RGB clouds, each rule against a plain re-computation;
the build writes them (`points4096/`, `points8192/`), records them like the clouds, rebuilds them
when damaged, pads (and counts) keyframes with too few points for 4,096, refuses (and counts) only
those without a single point; the describe loop hands them to a describer."""

from __future__ import annotations

import dataclasses
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from cgisnet.io.cloud import read_cloud_ply
from cgisnet.io.errors import FormatError, InputError
from cgisnet.io.hashing import stable_hash
from cgisnet.io.jsonio import read_json
from cgisnet.io.manifest import Manifest
from cgisnet.io.ply import read_ply
from cgisnet.io.scan_record import check_scan_record
from cgisnet.retrieval.describe import describe_keyframes, read_points_ply
from cgisnet.scannet import Scan
from cgisnet.scannetpr import BuildConfig, run_build
from cgisnet.scannetpr.baseline_clouds import (
    COARSER_GRIDS_M,
    FINER_GRIDS_M,
    adaptive_grid,
    authors_points4096,
    depth_box_points,
    dh3d_points8192,
)
from cgisnet.scannetpr.clouds import is_up_to_date
from cgisnet.scannetpr.crop import crop_frame
from cgisnet.scannetpr.summary import format_summary

SCAN = "scene0000_00"


# ---------------------------------------------------------------- plain re-computations


def _plain_depth_box(depth: np.ndarray, cam) -> tuple[list[float], list[float]]:
    """The box of every back-projected pixel with depth, one pixel at a time."""
    lo, hi = [math.inf] * 3, [-math.inf] * 3
    for v in range(depth.shape[0]):
        for u in range(depth.shape[1]):
            z = float(depth[v, u])
            if z > 0:
                p = ((u - cam.cx) * z / cam.fx, (v - cam.cy) * z / cam.fy, z)
                lo = [min(a, b) for a, b in zip(lo, p, strict=True)]
                hi = [max(a, b) for a, b in zip(hi, p, strict=True)]
    return lo, hi


def _to_camera(xyz_world: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """p_cam = R^T (p_world - t)."""
    return (xyz_world.astype(np.float64) - pose[:3, 3]) @ pose[:3, :3]


def _voxel_count(points: np.ndarray, dl: float) -> int:
    """Occupied voxels of a grid of cell dl (origin floor(min / dl) * dl), point by point."""
    p = np.asarray(points, np.float64)
    origin = [math.floor(m / dl) * dl for m in p.min(axis=0)]
    return len({tuple(math.floor((c - o) / dl) for c, o in zip(row, origin, strict=True))
                for row in p.tolist()})  # fmt: skip


def _authors_cell(points: np.ndarray) -> tuple[float, int]:
    """The authors' grid choice restated with their own formulas (`scale`)."""
    cell, n = 0.04, _voxel_count(points, 0.04)
    if n < 4096:
        count, scale = 0, 4096 // n + 1
        while scale > 1 and count < len(FINER_GRIDS_M):
            cell = FINER_GRIDS_M[count]
            n = _voxel_count(points, cell)
            count, scale = count + 1, 4096 // n + 1
    else:
        count, scale = 0, n // 4096 - 1
        while scale > 1 and count < len(COARSER_GRIDS_M):
            cell = COARSER_GRIDS_M[count]
            n = _voxel_count(points, cell)
            count, scale = count + 1, n // 4096 - 1
    return cell, n


def _plane(width_m: float, height_m: float, spacing_m: float) -> np.ndarray:
    """A lattice on the plane z = 1 (a spacing below a grid's cell fills every cell)."""
    xs = np.arange(spacing_m / 2, width_m, spacing_m)
    ys = np.arange(spacing_m / 2, height_m, spacing_m)
    x, y = np.meshgrid(xs, ys, indexing="ij")
    return np.stack([x.ravel(), y.ravel(), np.ones(x.size)], axis=1).astype(np.float32)


def _lines(count: int, length_m: float, spacing_m: float) -> np.ndarray:
    """`count` parallel lines along x, 0.2 m apart (never in one cell of a grid <= 0.1 m)."""
    xs = np.arange(spacing_m / 2, length_m, spacing_m)
    rows = [
        np.stack(
            [xs, np.full_like(xs, 0.2 * (k % 10) + 0.05), np.full_like(xs, 0.2 * (k // 10) + 1.05)],
            axis=1,
        )
        for k in range(count)
    ]
    return np.concatenate(rows).astype(np.float32)  # fmt: skip


# ---------------------------------------------------------------- the 4,096-point generator


def test_depth_box_points_is_the_depth_box_crop_without_a_sphere(small_camera, scene):
    rng = np.random.default_rng(3)
    xyz, rgb, label = scene.box_room(rng, 30000)
    pose = scene.look_at((0.4, 0.3, 1.2), (3.5, 2.6, 1.0))
    depth = scene.render_depth(xyz, pose, small_camera)
    got = depth_box_points(xyz, pose, depth, small_camera)
    lo, hi = (np.array(v) for v in _plain_depth_box(depth, small_camera))
    cam = _to_camera(xyz, pose)
    eps = 1e-9  # points on a face of the box (its z faces are rendered depths) may go either way
    inside = np.all((cam > lo + eps) & (cam < hi - eps), axis=1)
    near = np.all((cam >= lo - eps) & (cam <= hi + eps), axis=1)
    # in reconstruction order: every point inside the box, some of those on its faces, no other
    candidates, is_inside = cam[near], inside[near]
    matched, k = np.zeros(len(candidates), bool), 0
    for row in got:
        while not np.allclose(candidates[k], row, rtol=0, atol=1e-9):
            k += 1  # (a point on a face left out; running off the end fails the test)
        matched[k], k = True, k + 1
    assert matched[is_inside].all() and len(got) >= 1000
    # the official first crop, not the 2 m sphere the keyframe cloud keeps
    official = crop_frame(xyz, rgb, label, pose, depth, small_camera, BuildConfig())
    assert np.array_equal(official.box_points_camera, got)
    assert len(got) == official.num_first_crop > official.num_sphere
    assert depth_box_points(xyz, pose, np.zeros_like(depth), small_camera) is None
    far = depth_box_points(xyz, pose, depth, small_camera, depth_max_m=2.0)
    assert len(far) < len(got) and far[:, 2].max() <= 2.0 + 1e-9


@pytest.mark.parametrize(
    ("cloud", "want_cell"),
    [
        (("plane", 2.0, 1.0, 0.015), 0.02),  # 1,250 cells at 4 cm: finer, 5,000 at 2 cm
        (("plane", 0.8, 0.6, 0.009), 0.01),  # 300 at 4 cm, 1,200 at 2 cm, 4,800 at 1 cm
        (("plane", 4.0, 2.4, 0.035), 0.04),  # 6,000 at 4 cm: kept
        (("plane", 6.0, 4.0, 0.035), 0.05),  # 15,000 at 4 cm >= 3 x 4,096: 9,600 at 5 cm
        (("lines", 90, 10.0, 0.035), 0.08),  # 22,500 at 4 cm ... 12,870 at 7 cm, 11,250 at 8
    ],
)
def test_adaptive_grid_follows_the_authors_rule(cloud, want_cell):
    kind, *args = cloud
    points = (_plane if kind == "plane" else _lines)(*args)
    cell, n = _authors_cell(points)
    assert cell == want_cell  # the case exercises the branch it is named for
    sub, got_cell = adaptive_grid(points)
    assert got_cell == cell and len(sub) == n
    assert sub.dtype == np.float32


def _check_padded(made, grid: np.ndarray, key: str) -> None:
    """A padded cloud: every grid point in grid order, then duplicates of them, seeded by `key`."""
    n = len(grid)
    assert made.padded == n and made.xyz.shape == (4096, 3) and made.xyz.dtype == np.float32
    assert np.array_equal(made.xyz[:n], grid)
    rows = {r.tobytes() for r in grid}
    extra = [r.tobytes() for r in made.xyz[n:]]
    assert set(extra) <= rows  # duplicates of its own points, nothing made up
    assert len(set(extra)) < len(extra)  # drawn with replacement
    assert len({r.tobytes() for r in made.xyz}) == n


def test_too_few_points_are_padded_before_or_after_the_grid():
    few = _plane(0.5, 0.5, 0.01)  # 2,500 points, 1 cm apart: each alone in a 1.25 mm cell
    made = authors_points4096(few.astype(np.float64), "s/0")
    assert made.refused is None and made.box_points == 2500
    assert made.grid_m == FINER_GRIDS_M[-1]  # the finest grid of the adaptive rule
    # the finest grid's points are the box points themselves (one per cell, as float32)
    assert {r.tobytes() for r in made.xyz[:2500]} == {r.tobytes() for r in few}
    _check_padded(made, adaptive_grid(few)[0], "s/0")
    extra = made.xyz[2500:]
    assert 900 < len({r.tobytes() for r in extra}) < len(extra)  # ~1,180 distinct of 1,596 draws
    again = authors_points4096(few.astype(np.float64), "s/0")
    assert again.xyz.tobytes() == made.xyz.tobytes()  # the same key pads the same way
    assert authors_points4096(few.astype(np.float64), "s/1").xyz.tobytes() != made.xyz.tobytes()
    stacked = np.repeat(_plane(0.1, 0.1, 0.01), 50, axis=0)  # 5,000 points on 100 spots
    made = authors_points4096(stacked.astype(np.float64), "s/0")
    assert made.box_points == 5000 and made.grid_m == FINER_GRIDS_M[-1]
    _check_padded(made, adaptive_grid(stacked)[0], "s/0")
    assert made.padded == 100
    exact = _plane(0.64, 0.64, 0.01)  # exactly 4,096 distinct points: as they are, not padded
    made = authors_points4096(exact.astype(np.float64), "s/0")
    assert made.padded is None and np.array_equal(made.xyz, adaptive_grid(exact)[0])


def test_only_a_box_without_points_is_refused():
    empty = authors_points4096(np.zeros((0, 3)), "s/0")
    assert empty.xyz is None and empty.box_points == 0 and empty.padded is None
    assert "no reconstruction point in the depth box" in empty.refused
    assert "no depth box" in authors_points4096(None, "s/0").refused
    one = authors_points4096(np.array([[0.1, 0.2, 1.5]]), "s/0")  # one point is enough
    assert one.padded == 1 and np.all(one.xyz == np.float32([0.1, 0.2, 1.5]))


def test_the_4096_subset_is_uniform_without_replacement_seeded_by_the_key():
    rng = np.random.default_rng(5)
    box = rng.uniform([-2, -1.5, 0.5], [2, 1.5, 4.0], (40000, 3))  # a camera-frame box cloud
    made = authors_points4096(box, "scene0000_00/15")
    grid, cell = adaptive_grid(box.astype(np.float32))
    assert made.grid_m == cell == 0.10  # still >= 3 x 4,096 when the coarser list ends
    assert len(grid) >= 3 * 4096
    assert made.xyz.shape == (4096, 3) and made.xyz.dtype == np.float32
    rows = {r.tobytes() for r in grid}
    assert all(r.tobytes() in rows for r in made.xyz)  # grid points, unchanged
    assert len({r.tobytes() for r in made.xyz}) == 4096  # without replacement
    again = authors_points4096(box.copy(), "scene0000_00/15")
    assert again.xyz.tobytes() == made.xyz.tobytes()  # the same key draws the same subset
    other = authors_points4096(box, "scene0000_00/30")
    assert other.xyz.tobytes() != made.xyz.tobytes()
    # camera-frame metres as the authors stored them: not zero-meaned, not scaled
    assert made.xyz[:, 2].mean() > 1.5 and np.abs(made.xyz).max() > 1.5
    # uniform: the kept share is the same in each half of the box (4,096 / n each, within noise)
    index = {r.tobytes(): k for k, r in enumerate(grid)}
    picked = np.array([index[r.tobytes()] for r in made.xyz])
    left = grid[:, 0] < 0
    assert abs(left[picked].mean() - left.mean()) < 0.05


# ---------------------------------------------------------------- the 8,192-point rule


def test_more_than_8192_points_keep_the_nearest_to_the_centroid_shuffled():
    rng = np.random.default_rng(1)
    xyz = rng.normal(0, 1, (9000, 3)).astype(np.float32)
    rgb = rng.integers(0, 256, (9000, 3)).astype(np.uint8)
    got_xyz, got_rgb = dh3d_points8192(xyz, rgb, "scene0000_00/15")
    centre = [sum(xyz[:, k].astype(np.float64)) / len(xyz) for k in range(3)]
    d2 = [sum((float(p[k]) - centre[k]) ** 2 for k in range(3)) for p in xyz]
    nearest = sorted(range(len(xyz)), key=lambda i: d2[i])[:8192]
    want = {xyz[i].tobytes() + rgb[i].tobytes() for i in nearest}
    got = [got_xyz[i].tobytes() + got_rgb[i].tobytes() for i in range(len(got_xyz))]
    assert len(got) == 8192 and set(got) == want  # colour travels with its point
    in_sorted_order = [xyz[i].tobytes() + rgb[i].tobytes() for i in nearest]
    assert got != in_sorted_order  # shuffled
    again = dh3d_points8192(xyz, rgb, "scene0000_00/15")
    assert again[0].tobytes() == got_xyz.tobytes() and again[1].tobytes() == got_rgb.tobytes()
    other = dh3d_points8192(xyz, rgb, "scene0000_00/30")
    assert other[0].tobytes() != got_xyz.tobytes()
    assert {r.tobytes() for r in other[0]} == {r.tobytes() for r in got_xyz}


def test_fewer_than_8192_points_are_padded_with_seeded_duplicates():
    rng = np.random.default_rng(2)
    xyz = rng.normal(0, 1, (5000, 3)).astype(np.float32)
    rgb = rng.integers(0, 256, (5000, 3)).astype(np.uint8)
    got_xyz, got_rgb = dh3d_points8192(xyz, rgb, "k/0")
    assert got_xyz.shape == (8192, 3) and got_rgb.shape == (8192, 3)
    assert np.array_equal(got_xyz[:5000], xyz) and np.array_equal(got_rgb[:5000], rgb)
    rows = {xyz[i].tobytes(): rgb[i].tobytes() for i in range(5000)}
    assert all(rows[got_xyz[i].tobytes()] == got_rgb[i].tobytes() for i in range(5000, 8192))
    again = dh3d_points8192(xyz, rgb, "k/0")
    assert again[0].tobytes() == got_xyz.tobytes()
    assert dh3d_points8192(xyz, rgb, "k/1")[0].tobytes() != got_xyz.tobytes()
    exact = rng.normal(0, 1, (8192, 3)).astype(np.float32)
    kept, _ = dh3d_points8192(exact, np.zeros((8192, 3), np.uint8), "k/0")
    assert np.array_equal(kept, exact)  # exactly 8,192: as they are
    with pytest.raises(ValueError):
        dh3d_points8192(np.zeros((0, 3)), np.zeros((0, 3)), "k/0")


# ---------------------------------------------------------------- the build


def _record(out: Path, scan: str) -> dict:
    return read_json(out / "scans" / scan / "keyframes.json")


def _source_dir(world: Path, scan: str) -> Path:
    return next(d / scan for d in (world / "scans", world / "scans_test") if (d / scan).is_dir())


def test_the_build_writes_both_clouds_per_keyframe(tiny_build, tiny_world, tmp_path):
    manifest = Manifest.read(tiny_build)
    made = [kf for kf in manifest.keyframes if kf.points4096 is not None]
    assert made == list(manifest.keyframes)  # every keyframe has one (some padded)
    assert all(kf.points8192 is not None for kf in manifest.keyframes)
    for kf in manifest.keyframes:
        assert kf.points8192 == f"points8192/{kf.scan}/{kf.frame:06d}.ply"
        dh3d = read_points_ply(manifest.points_path(kf, "points8192"))
        cloud = read_cloud_ply(manifest.cloud_path(kf))
        want = dh3d_points8192(cloud.xyz, cloud.rgb, kf.id)
        assert np.array_equal(dh3d.xyz, want[0]) and np.array_equal(dh3d.rgb, want[1])
    record = _record(tiny_build, made[0].scan)
    full = {e["frame"] for e in record["keyframes"] if "points4096_padded" not in e}
    first = next(kf for kf in made if kf.scan == made[0].scan and kf.frame in full)
    assert first.points4096 == f"points4096/{first.scan}/{first.frame:06d}.ply"
    ply = read_ply(manifest.points_path(first, "points4096"))
    vertex = ply["vertex"].data
    assert vertex.dtype.names == ("x", "y", "z") and vertex.dtype["x"] == np.float32
    assert len(vertex) == 4096
    # from the scan, cut apart from the keyframe cloud: the same bytes the build wrote
    scan = Scan(_source_dir(tiny_world, first.scan))
    depth = scan.depth_mm(first.frame).astype(np.float32) / np.float32(1000.0)
    xyz = scan.reconstruction("high").xyz
    box = depth_box_points(xyz, first.pose, depth, scan.depth_intrinsics)
    again = authors_points4096(box, first.id)
    got = read_points_ply(manifest.points_path(first, "points4096"))
    assert got.xyz.tobytes() == again.xyz.tobytes()
    (entry,) = [e for e in record["keyframes"] if e["frame"] == first.frame]
    assert entry["points4096_grid_m"] == again.grid_m
    for kind in ("points4096", "points8192"):
        assert entry[f"{kind}_bytes"] == (tiny_build / entry[kind]).stat().st_size


def test_moved_build_resolves_the_point_clouds(tiny_build, tmp_path):
    out = Path(shutil.copytree(tiny_build, tmp_path / "build"))
    want = {kf.id: read_points_ply(Manifest.read(out).points_path(kf, "points8192")).xyz
            for kf in Manifest.read(out).keyframes}  # fmt: skip
    shutil.move(out, tmp_path / "elsewhere")
    manifest = Manifest.read(tmp_path / "elsewhere")
    for kf in manifest.keyframes:
        path = manifest.points_path(kf, "points8192")
        assert path.parent == tmp_path / "elsewhere" / "points8192" / kf.scan
        assert np.array_equal(read_points_ply(path).xyz, want[kf.id])
        assert manifest.points_path(kf, "points4096").is_file()
    gone = manifest.keyframes[0]
    manifest.points_path(gone, "points8192").unlink()
    with pytest.raises(FormatError, match=f"points8192 cloud of keyframe {gone.id}"):
        describe_keyframes(_Recorder("points8192"), manifest, [gone], progress=False)


def test_a_keyframe_with_too_few_box_points_is_padded_and_counted(tiny_build, tiny_world):
    manifest = Manifest.read(tiny_build)
    padded = {}
    for scan, info in manifest.doc["scans"].items():
        record = _record(tiny_build, scan)
        for entry in record["keyframes"]:  # official recipe: the first crop is the depth box
            assert "points4096_detail" not in entry and entry["points4096"] is not None
            if entry["num_first_crop"] < 4096:
                assert 1 <= entry["points4096_padded"] <= entry["num_first_crop"]
        n = sum("points4096_padded" in e for e in record["keyframes"])
        assert record["points4096_padded"] == info["points4096_padded"] == n
        assert record["points4096_refused"] == info["points4096_refused"] == 0
        if n:
            padded[scan] = n
    assert padded, "the tiny world has keyframes whose depth box holds < 4,096 points"
    assert manifest.doc["summary"]["points4096_padded"] == padded
    assert manifest.doc["summary"]["points4096_refused"] == {}
    short = []
    for kf in manifest.keyframes:
        (entry,) = [e for e in _record(tiny_build, kf.scan)["keyframes"] if e["frame"] == kf.frame]
        if "points4096_padded" in entry:
            short.append((kf, entry))
    assert len(short) == sum(padded.values())
    for kf, entry in short:  # the file: the padded cloud, its distinct points as recorded
        got = read_points_ply(manifest.points_path(kf, "points4096")).xyz
        assert got.shape == (4096, 3)
        assert len({r.tobytes() for r in got}) == entry["points4096_padded"]
        scan = Scan(_source_dir(tiny_world, kf.scan))
        depth = scan.depth_mm(kf.frame).astype(np.float32) / np.float32(1000.0)
        box = depth_box_points(scan.reconstruction("high").xyz, kf.pose, depth,
                               scan.depth_intrinsics)  # fmt: skip
        again = authors_points4096(box, kf.id)
        assert got.tobytes() == again.xyz.tobytes() and again.padded == entry["points4096_padded"]
        assert entry["points4096_grid_m"] == again.grid_m
    # a points4096 describer now describes every keyframe of a split (before: an error)
    split = short[0][0].split
    keyframes = manifest.split_keyframes(split)
    x, _ = describe_keyframes(_Recorder("points4096"), manifest, keyframes, progress=False)
    assert x.shape == (len(keyframes), 3)


def test_the_build_summary_counts_padded_keyframes(tiny_world, tmp_path):
    scan_dir = _source_dir(tiny_world, "scene0001_01")  # one of its keyframes is padded
    report = run_build(scan_dir, tmp_path / "out", BuildConfig(), progress=False)
    lines = format_summary(report, tmp_path / "out").splitlines()
    (line,) = [s for s in lines if "4,096" in s]
    assert "keyframes whose 4,096-point cloud is padded" in line and "scene0001_01 1" in line


def test_a_keyframe_without_a_depth_box_is_refused_and_counted(tiny_world, tmp_path):
    # Only the visible recipe can keep a keyframe whose depth box is empty: the official one's
    # keyframe cloud is cut from that box. A far limit below every depth leaves no box at all.
    scan_dir = _source_dir(tiny_world, SCAN)
    cfg = BuildConfig(crop="visible", depth_max_m=0.01, points8192=False)
    report = run_build(scan_dir, tmp_path / "out", cfg, progress=False)
    record = _record(tmp_path / "out", SCAN)
    n = len(record["keyframes"])
    assert n and record["points4096_refused"] == n and record["points4096_padded"] == 0
    assert all("no depth box" in e["points4096_detail"] for e in record["keyframes"])
    manifest = Manifest.read(tmp_path / "out")
    assert manifest.doc["summary"]["points4096_refused"] == {SCAN: n}
    for kf in manifest.keyframes:  # still a place with its cloud
        assert kf.points4096 is None and manifest.cloud_path(kf).is_file()
        with pytest.raises(InputError, match=f"{kf.id} has no points4096 cloud.*points4096_detail"):
            manifest.points_path(kf, "points4096")
    lines = format_summary(report, tmp_path / "out").splitlines()
    (line,) = [s for s in lines if "4,096" in s]
    assert "keyframes without a 4,096-point cloud" in line and f"{SCAN} {n}" in line


def test_a_deleted_or_truncated_point_cloud_is_rebuilt_by_a_re_run(
    tiny_build, tiny_world, tmp_path
):
    out = Path(shutil.copytree(tiny_build, tmp_path / "out"))
    manifest = Manifest.read(out)
    by_scan = {}
    for kf in manifest.keyframes:
        if kf.points4096 is not None:
            by_scan.setdefault(kf.scan, kf)
    (deleted, truncated), untouched = (
        list(by_scan.values())[:2],
        set(by_scan) - {kf.scan for kf in list(by_scan.values())[:2]},
    )
    manifest.points_path(deleted, "points4096").unlink()
    path = manifest.points_path(truncated, "points8192")
    path.write_bytes(path.read_bytes()[:-12])
    config_hash = stable_hash(BuildConfig().crop_dict())
    for kf in (deleted, truncated):
        record = _record(out, kf.scan)
        frames = record["frames_written"]
        assert not is_up_to_date(record, out, config_hash, record["inputs"], frames)
    record = _record(out, next(iter(untouched)))
    assert is_up_to_date(record, out, config_hash, record["inputs"], record["frames_written"])
    del record["points4096_padded"]  # a record from before the padding: made again
    assert not is_up_to_date(record, out, config_hash, record["inputs"], record["frames_written"])
    report = run_build(tiny_world, out, BuildConfig(), progress=False)
    assert report.complete and report.built == sorted([deleted.scan, truncated.scan])
    assert untouched <= set(report.up_to_date)
    for kf, kind in ((deleted, "points4096"), (truncated, "points8192")):
        rel = manifest.points_path(kf, kind).relative_to(out)
        assert (out / rel).read_bytes() == (tiny_build / rel).read_bytes()  # byte-identical
    assert run_build(tiny_world, out, BuildConfig(), progress=False).nothing_to_do


def test_switched_off_the_build_makes_none(tiny_world, tmp_path):
    scan_dir = _source_dir(tiny_world, SCAN)
    out = tmp_path / "out"
    run_build(scan_dir, out, BuildConfig(), progress=False)
    assert (out / "points4096" / SCAN).is_dir() and (out / "points8192" / SCAN).is_dir()
    off = BuildConfig(points4096=False, points8192=False)
    assert stable_hash(off.crop_dict()) != stable_hash(BuildConfig().crop_dict())
    assert run_build(scan_dir, out, off, overwrite=True, progress=False).built == [SCAN]
    assert not (out / "points4096" / SCAN).exists() and not (out / "points8192" / SCAN).exists()
    manifest = Manifest.read(out)
    assert manifest.keyframes
    for kf in manifest.keyframes:
        assert kf.points4096 is None and kf.points8192 is None
        for kind in ("points4096", "points8192"):
            with pytest.raises(InputError, match=f"{kind}=true"):
                manifest.points_path(kf, kind)
    assert manifest.doc["summary"]["points4096_refused"] == {}
    assert manifest.doc["summary"]["points4096_padded"] == {}
    with pytest.raises(ValueError, match="point kind"):
        manifest.points_path(manifest.keyframes[0], "points1024")
    with pytest.raises(ValueError, match="points4096 must be true or false"):
        BuildConfig(points4096="yes")


def test_record_point_fields_are_checked(tmp_path):
    entry = {"frame": 0, "index": 0, "num_points": 1, "centroid_world": [0, 0, 0],
             "camera_centre": [0, 0, 0], "pose": np.eye(4).tolist(), "cloud": "c.ply",
             "recipe": "official"}  # fmt: skip
    good = {"points4096": "p.ply", "points4096_bytes": 3, "points4096_grid_m": 0.04,
            "points4096_padded": 100, "points8192": None}  # fmt: skip
    check_scan_record({"keyframes": [{**entry, **good}], "points4096_refused": 0,
                       "points4096_padded": 1}, tmp_path)  # fmt: skip
    for bad, field in (
        ({"points4096": 5}, "keyframes[0].points4096"),
        ({"points8192": "p.ply", "points8192_bytes": -1}, "keyframes[0].points8192_bytes"),
        ({"points4096_detail": ["x"]}, "keyframes[0].points4096_detail"),
        ({"points4096_grid_m": 0}, "keyframes[0].points4096_grid_m"),
        ({"points4096_padded": 0}, "keyframes[0].points4096_padded"),
    ):
        with pytest.raises(FormatError) as err:
            check_scan_record({"keyframes": [{**entry, **bad}]}, tmp_path)
        assert err.value.field == field
    for field in ("points4096_refused", "points4096_padded"):
        with pytest.raises(FormatError) as err:
            check_scan_record({"keyframes": [], field: "2"}, tmp_path)
        assert err.value.field == field


# ---------------------------------------------------------------- the describe loop


class _Recorder:
    """A describer of the point baselines' clouds that keeps what it is handed."""

    name, dim = "recorder", 3

    def __init__(self, reads: str):
        self.reads, self.seen = reads, []

    def describe(self, clouds, keys=None):
        self.seen += list(zip(keys, clouds, strict=True))
        x = np.stack([np.abs(c.xyz).mean(axis=0) + 1e-3 for c in clouds])
        return x / np.linalg.norm(x, axis=1, keepdims=True)

    def config(self) -> dict:
        return {"reads": self.reads}


def test_describe_keyframes_hands_a_point_describer_its_clouds(tiny_build):
    manifest = Manifest.read(tiny_build)
    with_4096 = list(manifest.keyframes)  # every keyframe has one
    describer = _Recorder("points4096")
    x, _ = describe_keyframes(describer, manifest, with_4096, batch_size=3, progress=False)
    assert x.shape == (len(with_4096), 3)
    assert [k for k, _ in describer.seen] == [kf.id for kf in with_4096]
    for (_, cloud), kf in zip(describer.seen, with_4096, strict=True):
        assert cloud.xyz.shape == (4096, 3) and cloud.xyz[:, 2].mean() > 0.3  # camera frame
        assert not cloud.rgb.any() and not cloud.label.any()
        ply = read_ply(manifest.points_path(kf, "points4096"))["vertex"].data
        assert np.array_equal(cloud.xyz[:, 0], ply["x"])
    describer = _Recorder("points8192")
    describe_keyframes(describer, manifest, manifest.keyframes, progress=False)
    assert all(c.xyz.shape == (8192, 3) for _, c in describer.seen)
    assert any(c.rgb.any() for _, c in describer.seen)
    missing = dataclasses.replace(manifest.keyframes[0], points4096=None)
    with pytest.raises(InputError, match=f"keyframe {missing.id} has no points4096"):
        describe_keyframes(_Recorder("points4096"), manifest, [missing], progress=False)


def test_points_path_says_why_a_keyframe_has_none(tmp_path):
    from cgisnet.io.layout import BuildLayout
    from cgisnet.io.manifest import Keyframe

    kf = Keyframe(id="s/0", split="test", scene="s", scan="s", frame=0, index=0, cloud="c.ply",
                  centroid_world=np.zeros(3), camera_centre=np.zeros(3), pose=np.eye(4),
                  num_points=1, recipe="release")  # fmt: skip
    cases = (
        ({"sources": {"format": "scannetpr-release"}, "config": {"points4096": True}}, "release"),
        ({"config": {}}, "points8192=true"),  # a build made before the baseline clouds
        ({"config": {"points4096": True}}, "points4096_detail"),
    )
    for doc, why in cases:
        manifest = Manifest(BuildLayout(tmp_path), doc, (kf,), "id")
        kind = "points8192" if why == "points8192=true" else "points4096"
        with pytest.raises(InputError, match=why):
            manifest.points_path(kf, kind)
