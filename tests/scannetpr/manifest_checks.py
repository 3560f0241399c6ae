"""Independent re-computations of the build's rules from its artifacts (plain loops).

Loaded by file path through the `checks` fixture (tests/scannetpr/conftest.py).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from cgisnet.io.cloud import read_cloud_ply

BENCHMARK_20 = {1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 14, 16, 24, 28, 33, 34, 36, 39}


def load(out: Path, name: str):
    return json.loads((Path(out) / name).read_text())


def check_centroids(out: Path, manifest: dict) -> int:
    """World centroid from the PLY (mean + recorded offset) and the pose = the stored one."""
    for kf in manifest["keyframes"]:
        cloud = read_cloud_ply(Path(out) / kf["cloud"])
        assert len(cloud.xyz) == kf["num_points"] > 0
        assert np.abs(cloud.xyz.astype(np.float64).mean(axis=0)).max() < 1e-5  # zero-meaned
        c_cam = cloud.xyz.astype(np.float64).mean(axis=0) + cloud.centroid_camera
        pose = np.array(kf["pose"])
        world = pose[:3, :3] @ c_cam + pose[:3, 3]
        assert np.allclose(world, kf["centroid_world"], atol=1e-5), kf["id"]
        assert np.allclose(pose[:3, 3], kf["camera_centre"])
    return len(manifest["keyframes"])


def check_keyframe_rule(out: Path, manifest: dict) -> None:
    cfg = manifest["config"]
    for scan, info in manifest["scans"].items():
        record = load(out, info["record"])
        usable = [c for c in record["candidates"] if "centroid_world" in c]
        frames = [c["frame"] for c in record["candidates"]]
        assert frames == sorted(frames) and all(f % cfg["frame_step"] == 0 for f in frames)
        kept = []
        last = None
        for c in usable:
            keep = last is None or (
                math.dist(c["centroid_world"], last["centroid_world"]) > cfg["keyframe_centroid_m"]
                or math.dist(c["camera_centre"], last["camera_centre"]) > cfg["keyframe_camera_m"]
            )
            if keep:
                kept.append(c["frame"])
                last = c
            assert keep == c["keyframe"], (scan, c["frame"])
        mine = [k for k in manifest["keyframes"] if k["scan"] == scan]
        assert [k["frame"] for k in mine] == kept
        assert [k["index"] for k in mine] == list(range(len(mine)))


def _by_scan(manifest: dict, split: str) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    for kf in manifest["keyframes"]:
        if kf["split"] == split:
            out.setdefault(kf["scan"], []).append(kf)
    return out


def check_tuples(out: Path, manifest: dict) -> int:
    cfg = manifest["config"]
    pairs = 0
    for split in manifest["splits"]:
        doc = load(out, manifest["tuples"][split])
        for scan, kfs in _by_scan(manifest, split).items():
            entry = doc["scans"][scan]
            assert entry["scene"] == manifest["scans"][scan]["scene"]
            for j, a in enumerate(kfs):
                d = [math.dist(a["centroid_world"], b["centroid_world"]) for b in kfs]
                pos = [k for k in range(len(kfs)) if k != j and d[k] < cfg["positive_m"]]
                neg = [k for k in range(len(kfs)) if d[k] > cfg["negative_m"]]
                assert entry["positives"][j] == pos and entry["negatives"][j] == neg
                pairs += len(pos)
    return pairs


def check_ground_truth(out: Path, manifest: dict) -> tuple[int, int]:
    cfg = manifest["config"]
    n_db = n_q = 0
    for split in manifest["splits"]:
        doc = load(out, manifest["eval"][split])
        matches = {q["id"]: q["matches"] for q in doc["queries"]}
        db_all = set(doc["database"])
        for _scan, kfs in _by_scan(manifest, split).items():
            db = []
            for kf in kfs:
                if all(
                    math.dist(kf["centroid_world"], d["centroid_world"]) >= cfg["database_m"]
                    for d in db
                ):
                    db.append(kf)
            assert {d["id"] for d in db} == {k["id"] for k in kfs if k["id"] in db_all}
            for kf in kfs:
                assert "database" not in kf  # membership lives in eval/<split>.json only
                if kf in db:
                    continue
                want = [
                    d["id"]
                    for d in db
                    if math.dist(kf["centroid_world"], d["centroid_world"]) < cfg["success_m"]
                ]
                assert matches[kf["id"]] == want and want
            n_db += len(db)
            n_q += len(kfs) - len(db)
        assert len(doc["database"]) + len(doc["queries"]) == sum(
            k["split"] == split for k in manifest["keyframes"]
        )
    return n_db, n_q


def check_labels(out: Path, manifest: dict) -> set[int]:
    seen: set[int] = set()
    for kf in manifest["keyframes"]:
        seen |= set(np.unique(read_cloud_ply(Path(out) / kf["cloud"]).label).tolist())
    assert seen <= BENCHMARK_20 | {0}, seen - BENCHMARK_20
    return seen


def points_behind_depth(out: Path, manifest: dict, scan_dirs: dict[str, Path], slack_m: float):
    """(points behind the frame's depth by more than the tolerance + slack, points checked).

    A grid cell's barycentre is compared with the largest depth in the 3 × 3 pixels around it."""
    from cgisnet.scannet import Scan

    cfg = manifest["config"]
    behind = checked = 0
    for kf in manifest["keyframes"]:
        scan = Scan(scan_dirs[kf["scan"]])
        depth = scan.frame(kf["frame"]).depth_m
        intr = scan.depth_intrinsics
        cloud = read_cloud_ply(Path(out) / kf["cloud"])
        for p in cloud.xyz.astype(np.float64) + cloud.centroid_camera:
            u = math.floor(intr.fx * p[0] / p[2] + intr.cx + 0.5)
            v = math.floor(intr.fy * p[1] / p[2] + intr.cy + 0.5)
            patch = depth[max(v - 1, 0) : v + 2, max(u - 1, 0) : u + 2]
            if patch.size == 0 or patch.max() <= 0:
                continue
            d = float(patch.max())
            checked += 1
            tol = cfg["depth_tolerance_m"] + cfg["depth_tolerance_frac"] * d + slack_m
            behind += p[2] > d + tol
    return behind, checked


def tree_bytes(root: Path) -> dict[str, bytes]:
    root = Path(root)
    return {
        p.relative_to(root).as_posix(): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }
