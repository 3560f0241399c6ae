"""The builder accepts nothing silently: NaN vertices are counted, an all-NaN mesh is refused,
paths and worker counts that cannot work are one-line errors."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from cgisnet.io.errors import CgisnetError
from cgisnet.io.jsonio import read_json
from cgisnet.io.manifest import Manifest
from cgisnet.scannetpr import BuildConfig, run_build
from cgisnet.scannetpr.summary import format_summary

SCAN = "scene0200_00"
CFG = BuildConfig(segmentation_frames=False)


@pytest.fixture(scope="module")
def base_scan(tmp_path_factory, scene):
    return scene.make_scan(tmp_path_factory.mktemp("inputs_base"), SCAN, seed=3, n_frames=31)


@pytest.fixture
def scan(base_scan, tmp_path):
    target = tmp_path / "world" / SCAN
    shutil.copytree(base_scan, target)
    return target


def _nan_mesh(scan_dir, rows) -> int:
    from cgisnet.scannet import read_mesh_vertices, write_mesh_ply

    path = scan_dir / f"{SCAN}_vh_clean.ply"
    xyz, rgb = read_mesh_vertices(path)
    xyz[rows] = np.nan
    write_mesh_ply(path, xyz, rgb)
    return int(np.isnan(xyz).any(axis=1).sum())


def _record(out):
    return read_json(out / "scans" / SCAN / "keyframes.json")


def test_nan_vertices_are_counted_and_the_rest_is_built(scan, tmp_path):
    clean = tmp_path / "clean"
    run_build(scan, clean, CFG, progress=False)
    dropped = _nan_mesh(scan, slice(0, 7))
    out = tmp_path / "out"
    report = run_build(scan, out, CFG, progress=False)
    record = _record(out)
    assert record["status"] == "ok" and record["num_nonfinite_vertices"] == dropped == 7
    assert record["num_reconstruction_points"] == _record(clean)["num_reconstruction_points"] - 7
    summary = Manifest.read(out).doc["summary"]
    assert summary["nonfinite_vertices"] == {SCAN: 7}
    assert f"coordinates dropped: 7 in 1 scan(s): {SCAN} 7" in format_summary(report, out)
    assert len(record["keyframes"]) == len(_record(clean)["keyframes"])


def test_an_all_nan_mesh_refuses_the_scan_naming_the_mesh(scan, tmp_path):
    _nan_mesh(scan, slice(None))
    out = tmp_path / "out"
    run_build(scan, out, CFG, progress=False)
    record = _record(out)
    assert record["status"] == "failed"
    assert record["error"].startswith("FormatError")
    failed = Manifest.read(out).doc["summary"]["scans_failed"]
    assert f"{SCAN}_vh_clean.ply" in failed[SCAN]


@pytest.mark.parametrize("where", ["same", "out_inside_scans", "scans_inside_out"])
def test_output_and_input_folders_must_not_nest(scan, tmp_path, where):
    world = scan.parent
    out, scans = {
        "same": (world, world),
        "out_inside_scans": (world / "build", world),
        "scans_inside_out": (tmp_path, world),
    }[where]
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    with pytest.raises(CgisnetError, match="--out") as err:
        run_build(scans, out, CFG, progress=False)
    assert str(out) in str(err.value) and str(scans) in str(err.value)
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before  # nothing written


@pytest.mark.parametrize("workers", [0, -1])
def test_fewer_than_one_worker_is_refused(scan, tmp_path, workers):
    with pytest.raises(CgisnetError, match="workers"):
        run_build(scan, tmp_path / "out", CFG, workers=workers, progress=False)
    assert not (tmp_path / "out").exists()


def test_an_existing_file_as_out_is_a_one_line_error(scan, tmp_path, capsys):
    from cgisnet.cli import main

    out = tmp_path / "out.txt"
    out.write_text("not a folder")
    assert main(["build", "--scans", str(scan), "--out", str(out), "--no-progress"]) == 1
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1, lines
    assert lines[0].startswith("cgisnet build: error:") and str(out) in lines[0]
    assert out.read_text() == "not a folder"
