"""Labels that map to nothing are counted, warned about or refused; never silently all zeros."""

from __future__ import annotations

import logging
import shutil

import numpy as np
import pytest

from cgisnet.io.jsonio import read_json
from cgisnet.io.manifest import Manifest
from cgisnet.scannetpr import BuildConfig, run_build
from cgisnet.scannetpr.summary import format_summary

SCAN = "scene0100_00"


@pytest.fixture(scope="module")
def base_scan(tmp_path_factory, scene):
    """One small labelled scan (labels.ply), made once; tests copy it."""
    return scene.make_scan(tmp_path_factory.mktemp("labels_base"), SCAN, seed=7, n_frames=31)


@pytest.fixture
def scan(base_scan, tmp_path):
    """A fresh copy of the base scan inside `tmp_path/world/` (tsv may go in `world/`)."""
    target = tmp_path / "world" / SCAN
    shutil.copytree(base_scan, target)
    return target


def _mesh_size(scan_dir) -> int:
    from cgisnet.scannet import read_mesh_vertices

    return len(read_mesh_vertices(scan_dir / f"{SCAN}_vh_clean.ply")[0])


def _json_labels(scan_dir, categories_of_segment, table: dict[str, int]):
    """Replace labels.ply by segs + aggregation (one segment per 100 vertices) and a tsv."""
    from cgisnet.scannet import LabelRow, SegGroup, write_aggregation, write_label_map, write_segs

    (scan_dir / f"{SCAN}_vh_clean_2.labels.ply").unlink()
    n = _mesh_size(scan_dir)
    seg = np.arange(n) // 100
    write_segs(scan_dir / f"{SCAN}_vh_clean.segs.json", SCAN, seg)
    by_label: dict[str, list[int]] = {}
    for s in np.unique(seg):
        by_label.setdefault(categories_of_segment(int(s)), []).append(int(s))
    groups = [SegGroup(k, k, segs, label) for k, (label, segs) in enumerate(by_label.items())]
    write_aggregation(scan_dir / f"{SCAN}_vh_clean.aggregation.json", SCAN, groups, "segs.json")
    rows = [LabelRow(k, raw, raw, 1, nyu, raw) for k, (raw, nyu) in enumerate(table.items())]
    write_label_map(scan_dir.parent / "scannetv2-labels.combined.tsv", rows)
    return seg


def _labels_ply(scan_dir, change):
    from cgisnet.scannet import read_labels_ply, write_labels_ply

    path = scan_dir / f"{SCAN}_vh_clean_2.labels.ply"
    xyz, rgb, label = read_labels_ply(path)
    write_labels_ply(path, xyz, rgb, change(label.copy()).astype(np.uint16))
    return label


def _build(scan_dir, out):
    report = run_build(scan_dir, out, BuildConfig(segmentation_frames=False), progress=False)
    manifest = Manifest.read(out).doc
    return report, manifest, read_json(out / "scans" / SCAN / "keyframes.json")


def test_a_table_matching_no_category_refuses_the_scan_naming_the_file(scan, tmp_path):
    _json_labels(scan, lambda s: "chair" if s % 2 else "table", {"sofa": 6, "bed": 4})
    _, manifest, record = _build(scan, tmp_path / "out")
    assert record["status"] == "failed"
    error = manifest["summary"]["scans_failed"][SCAN]
    assert f"{SCAN}_vh_clean.aggregation.json" in error and "scannetv2-labels" in error
    assert "chair" in error  # an example of what matched nothing
    assert manifest["keyframes"] == []


def test_labels_absent_from_the_table_are_counted_and_warned_past_the_threshold(
    scan, tmp_path, caplog
):
    seg = _json_labels(scan, lambda s: "wall" if s % 3 == 0 else "mystery", {"wall": 1})
    with caplog.at_level(logging.WARNING):
        report, manifest, record = _build(scan, tmp_path / "out")
    unmapped = int((seg % 3 != 0).sum())
    assert record["status"] == "ok" and record["has_labels"]
    assert record["labels"]["labelled_points"] == len(seg)
    assert record["labels"]["unmapped_points"] == unmapped
    assert record["labels"]["unmapped_labels"] == ["mystery"]
    assert manifest["summary"]["labels_unmapped"][SCAN]["unmapped_points"] == unmapped
    assert manifest["scans"][SCAN]["unmapped_label_points"] == unmapped
    warned = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert any(SCAN in m and "mystery" in m for m in warned), warned
    printed = format_summary(report, tmp_path / "out")
    assert f"warning: {SCAN}: {unmapped} of {len(seg)} labelled points map to nothing" in printed


def test_a_few_unknown_label_ids_are_counted_without_a_warning(scan, tmp_path, caplog):
    def some_999(label):
        label[:50] = 999
        return label

    _labels_ply(scan, some_999)
    with caplog.at_level(logging.WARNING):
        _, manifest, record = _build(scan, tmp_path / "out")
    assert record["status"] == "ok"
    assert record["labels"]["unmapped_points"] == 50
    assert record["labels"]["unmapped_labels"] == ["999"]
    assert manifest["summary"]["labels_unmapped"][SCAN]["unmapped_points"] == 50
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING and "999" in r.message]


def test_labels_ply_ids_that_are_no_class_refuse_the_scan_naming_the_file(scan, tmp_path):
    _labels_ply(scan, lambda label: np.where(label > 0, 999, 0))
    _, manifest, record = _build(scan, tmp_path / "out")
    assert record["status"] == "failed"
    error = manifest["summary"]["scans_failed"][SCAN]
    assert f"{SCAN}_vh_clean_2.labels.ply" in error and "999" in error


def test_segments_without_aggregation_are_reported_unlabelled_naming_the_missing_file(
    scan, tmp_path, caplog
):
    _json_labels(scan, lambda s: "wall", {"wall": 1})
    (scan / f"{SCAN}_vh_clean.aggregation.json").unlink()
    with caplog.at_level(logging.WARNING):
        report, manifest, record = _build(scan, tmp_path / "out")
    assert record["status"] == "ok" and not record["has_labels"]
    missing = f"{SCAN}_vh_clean.aggregation.json"
    assert missing in record["labels"]["unlabelled"]
    assert missing in manifest["summary"]["scans_unlabelled"][SCAN]
    warned = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert any(SCAN in m and missing in m for m in warned), warned
    assert f"scan unlabelled: {SCAN}: {missing}" in format_summary(report, tmp_path / "out")
