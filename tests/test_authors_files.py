"""From the authors' files to Table I (#26): a tiny synthetic build turned into the authors'
ScanNetPR layout (clouds, poses, split lists, and their pickles written as their scripts write
them), read and checked by `cgisnet build`, then evaluated with a checkpoint converted by
`cgisnet import-checkpoint` from the authors' format; a pickle that would run code is refused."""

from __future__ import annotations

import importlib.util
import json
import os
import pickle
import shutil
from pathlib import Path

import numpy as np
import plyfile
import pytest

from cgisnet.cli import main
from cgisnet.io.cloud import read_cloud_ply
from cgisnet.io.errors import FormatError
from cgisnet.io.manifest import Manifest
from cgisnet.scannetpr import BuildConfig, run_build
from cgisnet.scannetpr.release import ReleaseError


def _golden():
    path = Path(__file__).parent / "models" / "authors_golden.py"
    spec = importlib.util.spec_from_file_location("cgisnet_tests_authors_golden", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _write_ply(path: Path, xyz, rgb, label) -> None:
    """As the authors' utils/ply.py: binary, numpy type names, the label property `class`."""
    fields = [(n, "float32") for n in "xyz"] + [(n, "uint8") for n in ("red", "green", "blue")]
    data = np.empty(len(xyz), [*fields, ("class", "int32")])
    for k, n in enumerate("xyz"):
        data[n] = xyz[:, k]
    for k, n in enumerate(("red", "green", "blue")):
        data[n] = rgb[:, k]
    data["class"] = label
    path.parent.mkdir(parents=True, exist_ok=True)
    plyfile.PlyData([plyfile.PlyElement.describe(data, "vertex")]).write(str(path))


def _pos_neg(centroids: np.ndarray) -> list[tuple[list, list]]:
    """The authors' generator's loop (feature_embedding_data_generator.py, docs/paper.md E.4)."""
    out = [([], []) for _ in centroids]
    for i, query in enumerate(centroids):
        for j in range(i + 1, len(centroids)):
            dist = np.linalg.norm(query - centroids[j])
            if dist > 4.0:
                out[i][1].append(j)
                out[j][1].append(i)
            if dist < 2.0:
                out[i][0].append(j)
                out[j][0].append(i)
    return out


def write_authors_release(build: Path, world: Path, root: Path) -> Path:
    """`build` (a cgisnet build of `world`) in the layout of the authors' ScanNetPR."""
    from cgisnet.scannet import write_matrix_txt

    doc = Manifest.read(build).doc
    bench = root / "tools" / "Tasks" / "Benchmark"
    bench.mkdir(parents=True)
    for name in ("scannetv2_train.txt", "scannetv2_val.txt", "scannetv2_test.txt"):
        shutil.copy(world / name, bench / name)
    names, sizes, centroids = {}, {}, {}
    for kf in doc["keyframes"]:
        scan, i = kf["scan"], kf["frame"]
        d = root / "scans" / scan
        cloud = read_cloud_ply(build / kf["cloud"])
        name = f"{scan}_{i}_sub.ply"
        _write_ply(d / "input_pcd_0mean" / name, cloud.xyz, cloud.rgb, cloud.label)
        unmeaned = (cloud.xyz.astype(np.float64) + cloud.centroid_camera).astype(np.float32)
        _write_ply(d / "input_pcd" / name, unmeaned, cloud.rgb, cloud.label)
        write_matrix_txt(d / "pose" / f"{i}.txt", np.array(kf["pose"]))
        for sub in ("scans", "scans_test"):
            if (world / sub / scan / f"{scan}.txt").is_file():
                shutil.copy(world / sub / scan / f"{scan}.txt", d / f"{scan}.txt")
        names.setdefault(scan, []).append(name)
        sizes.setdefault(scan, []).append(len(cloud.xyz))
        centroids.setdefault(scan, []).append(kf["centroid_world"])
    vlad = root / "VLAD_triplets"
    vlad.mkdir()
    lists = {
        "vlad_pcd": names,
        "vlad_pos_neg": {s: _pos_neg(np.array(c)) for s, c in centroids.items()},
        "pcd_size": sizes,
    }
    for stem, data in lists.items():
        with open(vlad / f"{stem}.pkl", "wb") as f:
            pickle.dump(data, f)
    radii = (0.1, 0.2, 0.96, 1.92, 3.84)
    limits = {
        f"random_9000_{0.04 * 2**k:.3f}_{r:.3f}": np.int64(30 + 10 * k) for k, r in enumerate(radii)
    }
    calibrations = {
        "neighbors_limits": limits,
        "batch_limits": {"random_2.000_0.040_1_9000": float(np.float64(61234.5))},
        "max_in_limits": {"random_2.000_0.040": 9000},
    }
    for stem, data in calibrations.items():
        with open(root / f"{stem}.pkl", "wb") as f:
            pickle.dump(data, f)
    return root


@pytest.fixture(scope="module")
def release(tiny_build, tiny_world, tmp_path_factory) -> Path:
    return write_authors_release(tiny_build, tiny_world, tmp_path_factory.mktemp("release"))


@pytest.fixture(scope="module")
def converted(tmp_path_factory, release) -> Path:
    """The golden authors' stage-2 log (colour), converted with the release's neighbour limits."""
    root = tmp_path_factory.mktemp("authors_logs")
    _, s2_log = _golden().write_authors_logs(root, "colour")
    out = root / "cgisnet.pt"
    limits = release / "neighbors_limits.pkl"
    assert (
        main(
            ["import-checkpoint", str(s2_log), "--out", str(out), "--neighbor-limits", str(limits)]
        )
        == 0
    )
    return out


def test_from_the_authors_files_to_table_one(release, converted, tiny_build, tmp_path):
    build = tmp_path / "build"
    assert main(["build", "--scans", str(release), "--out", str(build), "--no-progress"]) == 0
    got, want = Manifest.read(build).doc, Manifest.read(tiny_build).doc
    assert got["sources"]["format"] == "scannetpr-release"
    assert [k["id"] for k in got["keyframes"]] == [k["id"] for k in want["keyframes"]]
    assert {s: v for s, v in got["splits"].items()} == {s: v for s, v in want["splits"].items()}
    check = json.loads((build / "release_check.json").read_text())
    assert sorted(check["read"]) == sorted(
        [
            "vlad_pcd",
            "vlad_pos_neg",
            "pcd_size",
            "neighbors_limits",
            "batch_limits",
            "max_in_limits",
        ]
    )
    assert check["pairs_differ"] == 0 and check["pairs_same"] == len(got["keyframes"])
    results = {}
    for name, dataset in (("release", build), ("ours", tiny_build)):
        out = tmp_path / f"{name}.json"
        argv = [
            "evaluate",
            "--dataset",
            str(dataset),
            "--method",
            str(converted),
            "--out",
            str(out),
        ]
        assert main([*argv, "--no-progress"]) == 0
        results[name] = json.loads(out.read_text())
    assert results["release"]["method"] == "CGiS-Net (authors' weights)"
    for key in ("recall_at_k", "queries", "top1"):
        assert results["release"][key] == results["ours"][key], key


def test_a_pickle_that_would_run_code_in_the_release_is_refused(release, tmp_path, capsys):
    class RunsCode:
        def __reduce__(self):
            return os.system, (f"touch {tmp_path / 'ran'}",)

    copy = tmp_path / "release"
    shutil.copytree(release, copy)
    with open(copy / "VLAD_triplets" / "vlad_pos_neg.pkl", "wb") as f:
        pickle.dump({"scene0000_00": [([1], RunsCode())]}, f)
    assert (
        main(["build", "--scans", str(copy), "--out", str(tmp_path / "out"), "--no-progress"]) == 1
    )
    err = capsys.readouterr().err
    assert "vlad_pos_neg.pkl" in err and "system, refused without running it" in err
    assert not (tmp_path / "ran").exists()


def test_lists_that_do_not_match_the_clouds_say_where(release, tmp_path):
    copy = tmp_path / "release"
    shutil.copytree(release, copy)
    path = copy / "VLAD_triplets" / "vlad_pcd.pkl"
    with open(path, "rb") as f:
        names = pickle.load(f)  # our own file, written by the fixture
    scan = sorted(names)[0]
    names[scan] = names[scan][::-1]
    with open(path, "wb") as f:
        pickle.dump(names, f)
    with pytest.raises(FormatError, match=rf"vlad_pcd\.pkl: {scan}: expected its input_pcd_0mean"):
        run_build(copy, tmp_path / "out", BuildConfig(), progress=False)


def test_what_the_release_lacks_is_named_with_how_to_make_it(release, tmp_path):
    copy = tmp_path / "release"
    shutil.copytree(release, copy)
    for d in (copy / "scans").glob("*/input_pcd"):
        shutil.rmtree(d)
    with pytest.raises(
        ReleaseError, match=r"no input_pcd/ folder.*To make input_pcd/.*cgisnet build"
    ):
        run_build(copy, tmp_path / "out", BuildConfig(), progress=False)
    shutil.rmtree(copy)
    shutil.copytree(release, copy)
    for d in (copy / "scans").glob("*/pose"):
        shutil.rmtree(d)
    with pytest.raises(ReleaseError, match=r"no pose/ folder.*copy the scan's pose/ folder"):
        run_build(copy, tmp_path / "out2", BuildConfig(), progress=False)
