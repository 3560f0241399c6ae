"""The written world read back two ways: by an independent minimal reader written here from
ScanNet's format description (SPEC appendix), and by `cgisnet.scannet`; both must agree."""

from __future__ import annotations

import csv
import io
import json
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from plyfile import PlyData
from scipy.spatial import cKDTree

from cgisnet.scannet import BENCHMARK_NYU40_IDS, ScanNetRoot, SensReader
from cgisnet.synth import generate_world
from cgisnet.synth.presets import tiny_config

# ---- the independent reader ---------------------------------------------------------------


def read_info(path: Path) -> dict[str, str]:
    out = {}
    for line in path.read_text().splitlines():
        key, _, value = line.partition(" = ")
        out[key.strip()] = value.strip()
    return out


def read_matrix(path: Path) -> np.ndarray:
    return np.array([float(v) for v in path.read_text().split()]).reshape(4, 4)


def read_tsv(path: Path) -> dict[str, int]:
    with open(path, newline="") as f:
        return {
            row["raw_category"]: int(row["nyu40id"]) for row in csv.DictReader(f, delimiter="\t")
        }


def read_sens(path: Path):
    """Header dict and a list of (pose, colour uint8, depth uint16) for every frame."""
    data = path.read_bytes()
    at = 0

    def take(fmt: str):
        nonlocal at
        values = struct.unpack_from("<" + fmt, data, at)
        at += struct.calcsize("<" + fmt)
        return values

    (version,) = take("I")
    (name_len,) = take("Q")
    name = data[at : at + name_len].decode()
    at += name_len
    mats = np.array(take("64f")).reshape(4, 4, 4)
    color_comp, depth_comp, cw, ch, dw, dh, shift, n = take("iiIIIIfQ")
    header = dict(version=version, name=name, intrinsic_color=mats[0], intrinsic_depth=mats[2],
                  color_comp=color_comp, depth_comp=depth_comp, size=(cw, ch, dw, dh), shift=shift, n=n)  # fmt: skip
    frames = []
    for _ in range(n):
        pose = np.array(take("16f"), np.float64).reshape(4, 4)
        _, _, color_bytes, depth_bytes = take("QQQQ")
        color = np.array(Image.open(io.BytesIO(data[at : at + color_bytes])))
        at += color_bytes
        depth = np.frombuffer(zlib.decompress(data[at : at + depth_bytes]), "<u2").reshape(dh, dw)
        at += depth_bytes
        frames.append((pose, color, depth))
    (imu,) = take("Q")
    assert imu == 0 and at == len(data)
    return header, frames


def vertex_nyu40(scan_dir: Path, suffix: str, tsv: dict[str, int], segs_suffix: str) -> np.ndarray:
    scan = scan_dir.name
    seg = np.array(json.loads((scan_dir / f"{scan}{segs_suffix}").read_text())["segIndices"])
    agg = json.loads((scan_dir / f"{scan}{suffix}").read_text())
    label = np.zeros(seg.max() + 1, np.int64)
    for g in agg["segGroups"]:
        label[g["segments"]] = tsv[g["label"]]
    out = label[seg]
    out[~np.isin(out, BENCHMARK_NYU40_IDS)] = 0
    return out


# ---- tests ----------------------------------------------------------------------------------


def _scan_dirs(root: Path) -> list[Path]:
    return sorted(p for folder in ("scans", "scans_test") for p in (root / folder).iterdir())


def test_info_poses_intrinsics_agree(tiny_world):
    cfg = tiny_config()
    reader = ScanNetRoot(tiny_world)
    for d in _scan_dirs(tiny_world):
        info = read_info(d / f"{d.name}.txt")
        assert int(info["numDepthFrames"]) == int(info["numColorFrames"]) == cfg.frames_per_scan
        assert (int(info["depthWidth"]), int(info["depthHeight"])) == (
            cfg.depth_width,
            cfg.depth_height,
        )
        assert (int(info["colorWidth"]), int(info["colorHeight"])) == (
            cfg.color_width,
            cfg.color_height,
        )
        k_depth = read_matrix(d / "intrinsic" / "intrinsic_depth.txt")
        k_color = read_matrix(d / "intrinsic" / "intrinsic_color.txt")
        assert np.allclose([k_depth[0, 0], k_depth[1, 1], k_depth[0, 2], k_depth[1, 2]],
                           [float(info[k]) for k in ("fx_depth", "fy_depth", "mx_depth", "my_depth")])  # fmt: skip
        assert np.allclose(k_color[0, 0], float(info["fx_color"]))
        ids = sorted(int(p.stem) for p in (d / "pose").glob("*.txt"))
        assert ids == list(range(0, cfg.frames_per_scan, cfg.export_frame_skip))
        poses = np.stack([read_matrix(d / "pose" / f"{i}.txt") for i in ids])
        scan = reader.scan(d.name)
        r_ids, r_poses = scan.poses()
        assert list(r_ids) == ids and np.array_equal(np.isinf(r_poses), np.isinf(poses))
        np.testing.assert_allclose(r_poses[np.isfinite(poses)], poses[np.isfinite(poses)])
        assert scan.depth_intrinsics.fx == pytest.approx(k_depth[0, 0])
        for i, pose in zip(ids, poses, strict=True):
            if np.isfinite(pose).all():
                assert np.allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-6)
                assert np.allclose(pose[3], [0, 0, 0, 1])
            else:
                assert np.all(pose == -np.inf)  # lost tracking: every entry -inf, as ScanNet
            depth = np.array(Image.open(d / "depth" / f"{i}.png"))
            assert depth.dtype == np.uint16 and depth.shape == (cfg.depth_height, cfg.depth_width)
            color = Image.open(d / "color" / f"{i}.jpg")
            assert color.format == "JPEG" and color.size == (cfg.color_width, cfg.color_height)
            frame = scan.frame(i)
            assert np.array_equal(frame.depth_mm, depth) and frame.valid == np.isfinite(pose).all()
            assert np.array_equal(frame.color, np.array(color))
        marker = json.loads((d / ".synth_complete.json").read_text())
        assert marker["invalid_frames"] == round(cfg.invalid_pose_fraction * cfg.frames_per_scan)


@pytest.mark.slow
def test_labels_agree_and_are_nyu40(tiny_world):
    tsv = read_tsv(tiny_world / "scannetv2-labels.combined.tsv")
    assert all(1 <= v <= 40 for v in tsv.values())
    assert {"ceiling": 22, "lamp": 35, "pillow": 18, "box": 29}.items() <= tsv.items()
    reader = ScanNetRoot(tiny_world)
    for d in sorted((tiny_world / "scans").iterdir()):
        scan = d.name
        ply = PlyData.read(str(d / f"{scan}_vh_clean.ply"))
        vertex = ply["vertex"]
        assert [p.name for p in vertex.properties] == [
            "x",
            "y",
            "z",
            "red",
            "green",
            "blue",
            "alpha",
        ]
        faces = np.stack(ply["face"]["vertex_indices"])
        assert faces.shape[1] == 3 and faces.max() < vertex.count and len(faces) > vertex.count
        agg = json.loads((d / f"{scan}_vh_clean.aggregation.json").read_text())
        segs = json.loads((d / f"{scan}_vh_clean.segs.json").read_text())
        assert len(segs["segIndices"]) == vertex.count and segs["sceneId"] == scan
        assert agg["segmentsFile"] == f"scannet.{scan}_vh_clean.segs.json"
        groups = agg["segGroups"]
        assert [g["id"] for g in groups] == list(range(len(groups)))
        all_segments = np.concatenate([g["segments"] for g in groups])
        assert len(all_segments) == len(set(all_segments.tolist()))  # a segment is in one object
        assert set(all_segments.tolist()) <= set(segs["segIndices"])
        assert {g["label"] for g in groups} <= tsv.keys()
        ours = vertex_nyu40(d, "_vh_clean.aggregation.json", tsv, "_vh_clean.segs.json")
        theirs = reader.scan(scan).reconstruction("high").nyu40
        np.testing.assert_array_equal(ours, theirs)
        assert set(np.unique(ours)) <= {0, *BENCHMARK_NYU40_IDS} and {1, 2} <= set(np.unique(ours))
        labels = PlyData.read(str(d / f"{scan}_vh_clean_2.labels.ply"))["vertex"]
        low = PlyData.read(str(d / f"{scan}_vh_clean_2.ply"))["vertex"]
        assert labels.count == low.count and np.array_equal(labels["x"], low["x"])
        low_ours = vertex_nyu40(d, ".aggregation.json", tsv, "_vh_clean_2.0.010000.segs.json")
        np.testing.assert_array_equal(labels["label"], low_ours)


@pytest.mark.slow
def test_depth_agrees_with_mesh(tiny_world):
    """Back-projected depth pixels lie on the scan's mesh (within the 5 cm vertex spacing)."""
    cfg = tiny_config()
    for d in _scan_dirs(tiny_world)[::2]:
        info = read_info(d / f"{d.name}.txt")
        fx, fy, cx, cy = (float(info[k]) for k in ("fx_depth", "fy_depth", "mx_depth", "my_depth"))
        ply = PlyData.read(str(d / f"{d.name}_vh_clean.ply"))["vertex"]
        tree = cKDTree(np.stack([ply["x"], ply["y"], ply["z"]], 1))
        checked = 0
        for i in range(0, cfg.frames_per_scan, 3 * cfg.export_frame_skip):
            pose = read_matrix(d / "pose" / f"{i}.txt")
            if not np.isfinite(pose).all():
                continue
            z = np.array(Image.open(d / "depth" / f"{i}.png")).astype(np.float64) / 1000.0
            v, u = np.nonzero(z > 0)
            assert len(u) > 0.5 * z.size  # holes: glass, silhouettes, a few random ones
            cam = np.stack([(u - cx) * z[v, u] / fx, (v - cy) * z[v, u] / fy, z[v, u]], 1)
            world = cam @ pose[:3, :3].T + pose[:3, 3]
            dist, _ = tree.query(world)
            assert np.median(dist) < 0.03 and np.mean(dist < 0.06) > 0.95, (d.name, i)
            checked += 1
        assert checked >= 3


def test_rescans_share_the_scene_but_differ(tiny_world):
    d0, d1 = tiny_world / "scans" / "scene0000_00", tiny_world / "scans" / "scene0000_01"
    reader = ScanNetRoot(tiny_world)
    s0, s1 = reader.scan(d0.name), reader.scan(d1.name)
    assert s0.scene_id == s1.scene_id == "scene0000"
    assert (
        read_info(d0 / "scene0000_00.txt")["sceneType"]
        == read_info(d1 / "scene0000_01.txt")["sceneType"]
    )
    r0, r1 = s0.reconstruction(), s1.reconstruction()
    a0 = read_matrix_from_info(d0 / "scene0000_00.txt")
    a1 = read_matrix_from_info(d1 / "scene0000_01.txt")
    assert not np.allclose(a0, a1)  # scans are not aligned with each other...
    x0 = r0.xyz @ a0[:3, :3].T + a0[:3, 3]
    x1 = r1.xyz @ a1[:3, :3].T + a1[:3, 3]
    np.testing.assert_allclose(x0.min(0), x1.min(0), atol=0.01)  # ...but axis-aligned, one room
    np.testing.assert_allclose(x0.max(0), x1.max(0), atol=0.01)
    dist, idx = cKDTree(x1).query(x0)
    static = dist < 0.005
    assert 0.7 < static.mean() < 0.999  # most of the room stays, movable things moved
    colour_change = np.abs(r0.rgb[static].astype(int) - r1.rgb[idx[static]].astype(int)).mean()
    assert colour_change > 2  # other lighting
    _, p0 = s0.poses()
    _, p1 = s1.poses()
    ok = np.isfinite(p0).all(axis=(1, 2)) & np.isfinite(p1).all(axis=(1, 2))
    assert not np.allclose(p0[ok], p1[ok], atol=0.05)  # another trajectory


def read_matrix_from_info(path: Path) -> np.ndarray:
    return np.array([float(v) for v in read_info(path)["axisAlignment"].split()]).reshape(4, 4)


def test_sens_file_matches_export(tmp_path):
    cfg = tiny_config(scenes=1, scans_per_scene=1, frames_per_scan=40, export_frame_skip=10,
                      format="both", invalid_pose_fraction=0.25)  # fmt: skip
    generate_world(cfg, tmp_path)
    d = tmp_path / "scans" / "scene0000_00"
    header, frames = read_sens(d / "scene0000_00.sens")
    assert header["version"] == 4 and header["n"] == 40 == len(frames)
    assert (header["color_comp"], header["depth_comp"], header["shift"]) == (2, 1, 1000.0)
    assert header["size"] == (cfg.color_width, cfg.color_height, cfg.depth_width, cfg.depth_height)
    np.testing.assert_allclose(
        header["intrinsic_depth"], read_matrix(d / "intrinsic" / "intrinsic_depth.txt"), rtol=1e-6
    )
    invalid = [k for k, (pose, _, _) in enumerate(frames) if not np.isfinite(pose).all()]
    assert len(invalid) == 10 and all(np.all(frames[k][0] == -np.inf) for k in invalid)
    for i in range(0, 40, 10):
        pose, color, depth = frames[i]
        np.testing.assert_array_equal(depth, np.array(Image.open(d / "depth" / f"{i}.png")))
        exported = np.array(Image.open(d / "color" / f"{i}.jpg"))
        assert np.abs(color.astype(int) - exported.astype(int)).mean() < 1.0
        np.testing.assert_allclose(pose, read_matrix(d / "pose" / f"{i}.txt"), atol=1e-5)
    reader = SensReader(d / "scene0000_00.sens")
    ours = np.stack([f[0] for f in frames])
    assert len(reader) == 40 and np.array_equal(np.isinf(reader.poses()), np.isinf(ours))
    np.testing.assert_allclose(reader.poses()[np.isfinite(ours)], ours[np.isfinite(ours)])
