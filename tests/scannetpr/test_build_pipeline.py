"""The whole build on a small hand-made ScanNet-layout world: rules re-checked from the artifacts,
both recipes, idempotence, shards and workers give the same bytes."""

from __future__ import annotations

import dataclasses

import pytest

from cgisnet.io.manifest import Manifest
from cgisnet.scannetpr import BuildConfig, BuildError, run_build
from cgisnet.scannetpr.summary import format_summary


@pytest.fixture(scope="module")
def official(mini_world, tmp_path_factory):
    out = tmp_path_factory.mktemp("official")
    report = run_build(mini_world, out, BuildConfig(), progress=False)
    return out, report


def test_official_build_follows_every_rule(official, checks):
    out, report = official
    assert report.complete and len(report.built) == 4
    manifest = Manifest.read(out).doc
    assert manifest["split_order"] == ["train", "val", "test"]
    assert manifest["splits"]["train"] == ["scene0000_00", "scene0000_01"]
    assert checks.check_centroids(out, manifest) >= 12
    checks.check_keyframe_rule(out, manifest)
    assert checks.check_tuples(out, manifest) > 0
    n_db, n_q = checks.check_ground_truth(out, manifest)
    assert n_db >= 4 and n_q > 0
    labels = checks.check_labels(out, manifest)
    assert len(labels - {0}) >= 3
    assert manifest["scans"]["scene0000_01"]["scene"] == "scene0000"
    tuples = checks.load(out, "tuples/train.json")
    assert tuples["scans"]["scene0000_00"]["scene"] == tuples["scans"]["scene0000_01"]["scene"]
    summary = manifest["summary"]
    assert summary["splits"]["train"]["keyframes"] == sum(
        k["split"] == "train" for k in manifest["keyframes"]
    )
    assert "train" in format_summary(report, out)


@pytest.mark.slow
def test_visible_build_keeps_nothing_behind_the_depth(mini_world, official, tmp_path, checks):
    out = tmp_path / "visible"
    report = run_build(mini_world, out, BuildConfig(crop="visible"), progress=False)
    manifest = Manifest.read(out).doc
    assert report.complete and all(k["recipe"] == "visible" for k in manifest["keyframes"])
    checks.check_centroids(out, manifest)
    checks.check_keyframe_rule(out, manifest)
    checks.check_tuples(out, manifest)
    checks.check_ground_truth(out, manifest)
    checks.check_labels(out, manifest)
    dirs = {s: mini_world / "scans" / s for s in manifest["scans"]}
    behind, checked = checks.points_behind_depth(out, manifest, dirs, slack_m=0.02)
    assert checked > 1000 and behind == 0
    # The official recipe does keep surfaces hidden behind the room's inner box.
    official_out, _ = official
    behind_off, _ = checks.points_behind_depth(
        official_out, Manifest.read(official_out).doc, dirs, slack_m=0.02
    )
    assert behind_off > 0


def test_rerun_does_nothing(mini_world, official, checks):
    out, _ = official
    before = checks.tree_bytes(out)
    mtimes = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()}
    report = run_build(mini_world, out, BuildConfig(), progress=False)
    assert report.nothing_to_do and report.up_to_date == sorted(report.up_to_date)
    assert "nothing to do" in format_summary(report, out)
    assert checks.tree_bytes(out) == before
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()} == mtimes


@pytest.mark.slow
def test_shards_and_workers_give_the_same_bytes(mini_world, official, tmp_path, checks):
    out, _ = official
    want = checks.tree_bytes(out)
    sharded = tmp_path / "sharded"
    first = run_build(mini_world, sharded, BuildConfig(), shard=(0, 2), progress=False)
    assert not first.complete and len(first.built) == 2 and len(first.pending) == 2
    assert not (sharded / "manifest.json").exists()
    second = run_build(mini_world, sharded, BuildConfig(), shard=(1, 2), progress=False)
    assert second.complete
    assert checks.tree_bytes(sharded) == want
    pooled = tmp_path / "pooled"
    run_build(mini_world, pooled, BuildConfig(), workers=2, progress=False)
    assert checks.tree_bytes(pooled) == want


def test_split_selection_and_config_conflicts(mini_world, tmp_path):
    out = tmp_path / "out"
    report = run_build(mini_world, out, BuildConfig(), selected_splits=["val"], progress=False)
    assert list(report.manifest["splits"]) == ["val"] and report.built == ["scene0001_00"]
    with pytest.raises(BuildError, match="another config"):
        run_build(mini_world, out, BuildConfig(crop="visible"), progress=False)
    cfg = dataclasses.replace(BuildConfig(), positive_m=1.0)
    report = run_build(
        mini_world, out, cfg, selected_splits=["val"], overwrite=True, progress=False
    )
    assert report.built == ["scene0001_00"]  # --overwrite redoes the scan even if up to date
    moved = run_build(
        mini_world,
        out,
        cfg,
        selected_splits=["test"],
        progress=False,
        split_of={"scene0001_00": "test"},
    )
    assert moved.manifest["splits"]["test"] == ["scene0002_00", "scene0001_00"]
    with pytest.raises(BuildError, match="unknown split"):
        run_build(mini_world, out, cfg, selected_splits=["nope"], progress=False)


def test_cli_runs_from_a_saved_config(mini_world, official, tmp_path, capsys):
    from cgisnet.cli import main

    out, _ = official
    new = tmp_path / "again"
    argv = ["--scans", str(mini_world), "--out", str(new), "--no-progress", "--split", "test"]
    assert (
        main(["build", *argv, "--config", str(out / "config.json"), "--set", "crop=visible"]) == 0
    )
    assert Manifest.read(new).doc["config"]["crop"] == "visible"
    assert "test" in capsys.readouterr().out
    assert main(["build", *argv, "--split-of", "nope=test"]) == 1
    assert "no scan nope" in capsys.readouterr().err
