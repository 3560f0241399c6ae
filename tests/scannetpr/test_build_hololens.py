"""Real RGB-D data: ../shared/data/hololens-office imported (cgisnet.rgbd) and built."""

from __future__ import annotations

import pytest

from cgisnet.io.manifest import Manifest
from cgisnet.scannetpr import BuildConfig, run_build


@pytest.fixture(scope="module")
def hololens_scans(hololens_office, tmp_path_factory):
    rgbd = pytest.importorskip("cgisnet.rgbd", reason="cgisnet.rgbd (the importer) is not there")
    out = tmp_path_factory.mktemp("hololens_scans")
    # Every 3rd frame and a coarser fusion keep the import quick; frame_step 5 below then means
    # every 15th frame of the original sequence, as the official rule.
    config = rgbd.ImportConfig(frame_step=3, fusion=rgbd.FusionConfig(pixel_stride=2))
    rgbd.import_rgbd(hololens_office, out, config, progress=False)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("crop", ["official", "visible"])
def test_hololens_builds_keyframes_database_and_queries(crop, hololens_scans, tmp_path, checks):
    out = tmp_path / crop
    report = run_build(hololens_scans, out, BuildConfig(crop=crop, frame_step=5), progress=False)
    assert report.complete
    manifest = Manifest.read(out).doc
    assert manifest["split_order"] == ["test"]  # a folder without split lists is a test set
    counts = manifest["summary"]["splits"]["test"]
    assert counts["scans_ok"] == 1 and counts["keyframes"] >= 10
    assert counts["database"] >= 2 and counts["queries"] >= 5
    checks.check_centroids(out, manifest)
    checks.check_keyframe_rule(out, manifest)
    checks.check_ground_truth(out, manifest)
    checks.check_tuples(out, manifest)
    assert checks.check_labels(out, manifest) == {0}  # imported scans have no labels
    if crop == "visible":
        scan = manifest["splits"]["test"][0]
        few = {**manifest, "keyframes": manifest["keyframes"][:4]}
        behind, checked = checks.points_behind_depth(out, few, {scan: hololens_scans / scan}, 0.02)
        assert checked > 1000 and behind == 0
