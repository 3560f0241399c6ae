"""The builder on the synthetic world of cgisnet.synth (`tiny_world`): every rule re-checked."""

from __future__ import annotations

import pytest

from cgisnet.io.manifest import Manifest
from cgisnet.scannetpr import BuildConfig, run_build


@pytest.fixture(scope="module")
def world_builds(request, tmp_path_factory):
    try:
        world = request.getfixturevalue("tiny_world")
    except pytest.FixtureLookupError:
        pytest.skip("the tiny_world fixture (cgisnet.synth) is not available yet")
    outs = {}
    for crop in ("official", "visible"):
        outs[crop] = tmp_path_factory.mktemp(f"world_{crop}")
        report = run_build(world, outs[crop], BuildConfig(crop=crop), progress=False)
        assert report.complete
    return world, outs


@pytest.mark.parametrize("crop", ["official", "visible"])
def test_world_build_follows_every_rule(crop, world_builds, checks):
    _world, outs = world_builds
    out = outs[crop]
    manifest = Manifest.read(out).doc
    summary = manifest["summary"]
    assert not summary["scans_failed"], summary["scans_failed"]
    assert {"train", "test"} <= set(manifest["splits"])
    assert checks.check_centroids(out, manifest) > 0
    checks.check_keyframe_rule(out, manifest)
    checks.check_tuples(out, manifest)
    n_db, n_q = checks.check_ground_truth(out, manifest)
    assert n_db > 0 and n_q > 0
    labels = checks.check_labels(out, manifest)
    assert len(labels - {0}) >= 3  # labelled train scans carry 20-set labels
    for scan, info in manifest["scans"].items():
        assert info["has_labels"] == (info["split"] != "test"), scan


def test_world_visible_keeps_nothing_behind_the_depth(world_builds, checks):
    world, outs = world_builds
    manifest = Manifest.read(outs["visible"]).doc
    dirs = {}
    for parent in ("scans", "scans_test"):
        for d in (world / parent).glob("*"):
            dirs[d.name] = d
    few = {
        **manifest,
        "keyframes": manifest["keyframes"][:: max(1, len(manifest["keyframes"]) // 6)],
    }
    behind, checked = checks.points_behind_depth(outs["visible"], few, dirs, slack_m=0.02)
    assert checked > 500 and behind == 0
