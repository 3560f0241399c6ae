"""Benchmark of the ScanNetPR builder.

1. Keyframes built per second on a synthetic scan, for both crop recipes (the whole per-scan step:
   depth PNG decode, crop, sphere, grid, keyframe rule, PLY writes, record).
2. The vectorised crop against the per-point reference loops (tests/build/crop_reference.py) on the
   same frames, as a speed ratio (the reference runs on a subset of the reconstruction so it ends
   in reasonable time; the ratio is per point processed).

The scan is generated here (a furnished box room, ScanNet-like density and 640 × 480 depth), or
pass `--scan DIR` to time an existing scan folder (e.g. one from `cgisnet synth`).

    .venv/bin/python benchmarks/bench_build.py [--points 1500000] [--frames 40] [--scan DIR]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from cgisnet.geometry import Intrinsics
from cgisnet.scannetpr.config import BuildConfig
from cgisnet.scannetpr.crop import crop_frame
from cgisnet.scannetpr.pipeline import run_build

REPO = Path(__file__).resolve().parents[1]
DEPTH_CAMERA = Intrinsics(fx=577.6, fy=578.7, cx=318.9, cy=242.7, width=640, height=480)


def load_reference():
    path = REPO / "tests" / "build" / "crop_reference.py"
    spec = importlib.util.spec_from_file_location("crop_reference", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    eye, target, up = (np.asarray(v, np.float64) for v in (eye, target, up))
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    pose[:3, 3] = eye
    return pose


def furnished_room(rng, n: int, size=(6.0, 5.0, 2.8)):
    """Points on the room's six faces and on a few boxes (furniture), with colours and labels."""
    size = np.array(size)
    boxes = [
        ((1.0, 1.0, 0.0), (1.2, 0.8, 0.75), 7),
        ((4.0, 3.0, 0.0), (0.9, 1.8, 0.9), 6),
        ((0.2, 3.5, 0.0), (0.5, 1.2, 2.0), 10),
        ((3.0, 0.3, 0.0), (1.5, 0.5, 1.1), 3),
    ]
    pts, labels = [], []
    shells = [((0, 0, 0), size, 1), *boxes]
    per = n // len(shells)
    for origin, extent, label in shells:
        origin, extent = np.array(origin), np.array(extent)
        p = rng.uniform(0, 1, (per, 3)) * extent
        axis = rng.integers(0, 3, per)
        side = rng.integers(0, 2, per)
        p[np.arange(per), axis] = side * extent[axis]
        pts.append(p + origin)
        lab = np.full(per, label)
        if label == 1:  # the shell: floor (2) below, walls (1), ceiling (22 → ignored)
            lab[(axis == 2) & (side == 0)] = 2
            lab[(axis == 2) & (side == 1)] = 22
        labels.append(lab)
    xyz = np.concatenate(pts).astype(np.float32)
    rgb = rng.integers(0, 256, (len(xyz), 3)).astype(np.uint8)
    return xyz, rgb, np.concatenate(labels)


def render_depth(xyz, pose, intr: Intrinsics) -> np.ndarray:
    """z-buffer of the points with 3 × 3 splats, uint16 millimetres."""
    cam = (xyz.astype(np.float64) - pose[:3, 3]) @ pose[:3, :3]
    cam = cam[cam[:, 2] > 0.1]
    u = np.floor(intr.fx * cam[:, 0] / cam[:, 2] + intr.cx + 0.5).astype(np.int64)
    v = np.floor(intr.fy * cam[:, 1] / cam[:, 2] + intr.cy + 0.5).astype(np.int64)
    depth = np.full(intr.width * intr.height, np.inf)
    for du in (-1, 0, 1):
        for dv in (-1, 0, 1):
            uu, vv = u + du, v + dv
            ok = (uu >= 0) & (uu < intr.width) & (vv >= 0) & (vv < intr.height)
            np.minimum.at(depth, vv[ok] * intr.width + uu[ok], cam[ok, 2])
    depth[~np.isfinite(depth)] = 0
    return np.rint(depth.reshape(intr.height, intr.width) * 1000).astype(np.uint16)


def make_scan(parent: Path, n_points: int, n_frames: int, seed: int = 0) -> Path:
    from cgisnet.scannet import write_frame, write_intrinsics, write_labels_ply, write_mesh_ply

    rng = np.random.default_rng(seed)
    name = "scene0900_00"
    scan = parent / "scans" / name
    xyz, rgb, label = furnished_room(rng, n_points)
    write_mesh_ply(scan / f"{name}_vh_clean.ply", xyz, rgb)
    write_labels_ply(scan / f"{name}_vh_clean_2.labels.ply", xyz, rgb, label.astype(np.uint16))
    write_intrinsics(scan, DEPTH_CAMERA, DEPTH_CAMERA)
    for k in range(n_frames):  # only the candidate frames (ids multiple of 15) are written
        a = 2 * np.pi * k / n_frames
        eye = np.array([3.0 + 1.8 * np.cos(a), 2.5 + 1.4 * np.sin(a), 1.4])
        target = np.array([3.0 + 2.5 * np.cos(a + 2.0), 2.5 + 2.0 * np.sin(a + 2.0), 0.9])
        pose = look_at(eye, target)
        depth = render_depth(xyz, pose, DEPTH_CAMERA)
        write_frame(scan, 15 * k, np.zeros((48, 64, 3), np.uint8), depth, pose)
    return scan


def time_build(scans_root: Path, crop: str, work: Path) -> dict:
    out = work / f"out_{crop}"
    t0 = time.perf_counter()
    report = run_build(scans_root, out, BuildConfig(crop=crop), overwrite=True, progress=False)
    seconds = time.perf_counter() - t0
    summary = report.manifest["summary"]
    keyframes = sum(s["keyframes"] for s in summary["splits"].values())
    records = [json.loads(p.read_text()) for p in (out / "scans").glob("*/keyframes.json")]
    candidates = sum(len(r["candidates"]) for r in records)
    return {
        "crop": crop,
        "seconds": round(seconds, 3),
        "candidates": candidates,
        "keyframes": keyframes,
        "candidates_per_s": round(candidates / seconds, 2),
        "keyframes_per_s": round(keyframes / seconds, 2),
    }


def time_crop_vs_reference(scan_dir: Path, crop: str, frames: int, subset: int) -> dict:
    from cgisnet.scannet import Scan

    scan = Scan(scan_dir)
    recon = scan.reconstruction("high")
    labels = np.zeros(len(recon.xyz), np.int32) if recon.nyu40 is None else recon.nyu40
    rng = np.random.default_rng(0)
    pick = np.sort(rng.choice(len(recon.xyz), min(subset, len(recon.xyz)), replace=False))
    xyz, rgb, lab = recon.xyz[pick].astype(np.float64), recon.rgb[pick], labels[pick]
    cfg = BuildConfig(crop=crop)
    ref = load_reference()
    t_fast = t_ref = 0.0
    for fid in scan.frame_ids()[:frames]:
        frame = scan.frame(fid)
        depth = frame.depth_m
        t0 = time.perf_counter()
        fast = crop_frame(xyz, rgb, lab, frame.pose, depth, scan.depth_intrinsics, cfg)
        t1 = time.perf_counter()
        slow = ref.crop(xyz, rgb, lab, frame.pose, depth, scan.depth_intrinsics, cfg)
        t2 = time.perf_counter()
        t_fast, t_ref = t_fast + t1 - t0, t_ref + t2 - t1
        assert (fast is None) == (slow is None)
        if fast is not None:
            assert len(fast.points_camera) == len(slow[0])
            assert np.allclose(fast.points_camera, slow[0], atol=1e-5)
    return {
        "crop": crop,
        "frames": frames,
        "reconstruction_points": len(xyz),
        "vectorised_s_per_frame": round(t_fast / frames, 4),
        "reference_s_per_frame": round(t_ref / frames, 2),
        "speedup": round(t_ref / t_fast, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--points", type=int, default=1_500_000, help="reconstruction points")
    parser.add_argument("--frames", type=int, default=40, help="candidate frames in the scan")
    parser.add_argument("--scan", type=Path, help="time this scan folder instead")
    parser.add_argument("--ref-frames", type=int, default=2, help="frames for the reference ratio")
    parser.add_argument("--ref-points", type=int, default=100_000, help="points for the ratio")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        if args.scan is None:
            t0 = time.perf_counter()
            scan_dir = make_scan(work, args.points, args.frames)
            print(
                f"generated {scan_dir.name}: {args.points} points, {args.frames} frames "
                f"({time.perf_counter() - t0:.1f} s)"
            )
            root = work
        else:
            scan_dir = root = args.scan.resolve()
        rows = [time_build(root, crop, work) for crop in ("official", "visible")]
        for r in rows:
            print(
                f"build [{r['crop']:>8}]: {r['candidates']} candidates, {r['keyframes']} keyframes "
                f"in {r['seconds']} s -> {r['keyframes_per_s']} keyframes/s, "
                f"{r['candidates_per_s']} candidates/s"
            )
        ratios = [
            time_crop_vs_reference(scan_dir, crop, args.ref_frames, args.ref_points)
            for crop in ("official", "visible")
        ]
        for r in ratios:
            print(
                f"crop [{r['crop']:>8}] on {r['reconstruction_points']} points: vectorised "
                f"{r['vectorised_s_per_frame']} s/frame, per-point reference "
                f"{r['reference_s_per_frame']} s/frame -> {r['speedup']}x"
            )
        print(json.dumps({"build": rows, "crop_vs_reference": ratios}))


if __name__ == "__main__":
    main()
