"""The authors' ScanNetPR release layout, hand-made from one of our builds, reads back into the
same manifest (same centroids, pairs and database); without input_pcd/ the reader says why not."""

from __future__ import annotations

import shutil

import numpy as np
import plyfile
import pytest

from cgisnet.io.cloud import read_cloud_ply
from cgisnet.io.manifest import Manifest
from cgisnet.scannetpr import BuildConfig, run_build
from cgisnet.scannetpr.release import ReleaseError


def _write_release_ply(path, xyz, rgb, label):
    """As the authors' utils/ply.py: numpy type names, label property `class`."""
    data = np.empty(
        len(xyz),
        [
            ("x", "float32"),
            ("y", "float32"),
            ("z", "float32"),
            ("red", "uint8"),
            ("green", "uint8"),
            ("blue", "uint8"),
            ("class", "int32"),
        ],
    )
    for k, name in enumerate("xyz"):
        data[name] = xyz[:, k]
    for k, name in enumerate(("red", "green", "blue")):
        data[name] = rgb[:, k]
    data["class"] = label
    path.parent.mkdir(parents=True, exist_ok=True)
    plyfile.PlyData([plyfile.PlyElement.describe(data, "vertex")]).write(str(path))


@pytest.fixture(scope="module")
def release(mini_world, tmp_path_factory):
    """(release root, our build's manifest) for the mini world."""
    from cgisnet.scannet import write_matrix_txt

    built = tmp_path_factory.mktemp("built")
    run_build(mini_world, built, BuildConfig(), progress=False)
    manifest = Manifest.read(built).doc
    root = tmp_path_factory.mktemp("release")
    for name in ("scannetv2_train.txt", "scannetv2_val.txt", "scannetv2_test.txt"):
        shutil.copy(mini_world / name, root / name)
    for kf in manifest["keyframes"]:
        scan, i = kf["scan"], kf["frame"]
        d = root / "scans" / scan
        cloud = read_cloud_ply(built / kf["cloud"])
        _write_release_ply(
            d / "input_pcd_0mean" / f"{scan}_{i}_sub.ply", cloud.xyz, cloud.rgb, cloud.label
        )
        unmeaned = (cloud.xyz.astype(np.float64) + cloud.centroid_camera).astype(np.float32)
        _write_release_ply(
            d / "input_pcd" / f"{scan}_{i}_sub.ply", unmeaned, cloud.rgb, cloud.label
        )
        write_matrix_txt(d / "pose" / f"{i}.txt", np.array(kf["pose"]))
        (d / f"{scan}.txt").write_text("depthWidth = 80\ndepthHeight = 60\n")
    return root, manifest, built


def test_release_reads_into_the_same_manifest(release, tmp_path, checks):
    root, want, built = release
    out = tmp_path / "out"
    report = run_build(root, out, BuildConfig(), progress=False)
    assert report.complete
    got = Manifest.read(out).doc
    assert got["sources"]["format"] == "scannetpr-release"
    assert [k["id"] for k in got["keyframes"]] == [k["id"] for k in want["keyframes"]]
    for a, b in zip(got["keyframes"], want["keyframes"], strict=True):
        assert np.allclose(a["centroid_world"], b["centroid_world"], atol=1e-5)
        assert a["num_points"] == b["num_points"]
        assert a["recipe"] == "release"
    for split in want["splits"]:
        for step in ("tuples", "eval"):
            mine = checks.load(out, got[step][split])
            theirs = checks.load(built, want[step][split])
            assert {k: v for k, v in mine.items() if k != "format"} == {
                k: v for k, v in theirs.items() if k != "format"
            }
    checks.check_tuples(out, got)
    checks.check_ground_truth(out, got)
    checks.check_labels(out, got)
    assert run_build(root, out, BuildConfig(), progress=False).nothing_to_do


def test_release_without_input_pcd_says_what_cannot_be_recovered(release, tmp_path):
    root, want, _ = release
    copy = tmp_path / "release"
    shutil.copytree(root, copy)
    for d in (copy / "scans").glob("*/input_pcd"):
        shutil.rmtree(d)
    with pytest.raises(ReleaseError, match="cannot be recovered"):
        run_build(copy, tmp_path / "out", BuildConfig(), progress=False)
    report = run_build(
        copy, tmp_path / "out2", BuildConfig(), progress=False, release_centroids="camera"
    )
    got = Manifest.read(tmp_path / "out2").doc
    assert report.complete and len(got["keyframes"]) == len(want["keyframes"])
    for k in got["keyframes"]:
        assert k["centroid_world"] == k["camera_centre"]
