"""World generation: determinism, parallel = serial, resuming, splits, the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cgisnet.cli import main as cli_main
from cgisnet.scannet import ScanNetRoot, read_split
from cgisnet.synth import generate_world
from cgisnet.synth.capture import IN_PROGRESS, MARKER, ScanJob, generate_scan
from cgisnet.synth.config import SynthConfig
from cgisnet.synth.presets import tiny_config
from cgisnet.synth.rooms import ROOM_TYPES
from cgisnet.synth.world import assign_splits, plan_world

ANNOTATION_SUFFIXES = (
    "_vh_clean.segs.json", "_vh_clean.aggregation.json", "_vh_clean_2.0.010000.segs.json",
    ".aggregation.json", "_vh_clean_2.labels.ply",
)  # fmt: skip


def _files(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


@pytest.mark.slow
def test_parallel_generation_is_byte_identical(tiny_world, tmp_path):
    generate_world(tiny_config(workers=2), tmp_path)
    a, b = _files(tiny_world), _files(tmp_path)
    assert a.keys() == b.keys()
    assert [k for k in a if a[k] != b[k]] == []


def test_same_seed_same_bytes_other_seed_differs(tiny_world, tmp_path):
    cfg = tiny_config()
    job = plan_world(cfg)[0].jobs[1]
    generate_scan(cfg, job, tmp_path / "again")
    generate_scan(tiny_config(seed=1), job, tmp_path / "other")
    ref = _files(tiny_world / job.folder / job.scan_id)
    assert _files(tmp_path / "again" / job.folder / job.scan_id) == ref
    other = _files(tmp_path / "other" / job.folder / job.scan_id)
    differ = [k for k in ref if k in other and other[k] != ref[k]]
    assert (
        f"{job.scan_id}_vh_clean.ply" in differ
        and "pose/0.txt" in differ
        and "depth/0.png" in differ
    )


def test_splits_are_by_scene_and_test_scans_have_no_annotations(tiny_world):
    root = ScanNetRoot(tiny_world)
    splits = root.splits()
    assert all(len(splits[s]) == 2 for s in ("train", "val", "test"))
    scenes = {s: {i[:9] for i in ids} for s, ids in splits.items()}
    assert not (scenes["train"] & scenes["val"]) and not (scenes["train"] & scenes["test"])
    for split, ids in splits.items():
        assert ids == read_split(tiny_world / f"scannetv2_{split}.txt")
        for scan_id in ids:
            folder = tiny_world / ("scans_test" if split == "test" else "scans") / scan_id
            present = [s for s in ANNOTATION_SUFFIXES if (folder / f"{scan_id}{s}").exists()]
            assert present == ([] if split == "test" else list(ANNOTATION_SUFFIXES))
            assert (folder / f"{scan_id}_vh_clean.ply").is_file()
            assert (folder / f"{scan_id}_vh_clean_2.ply").is_file()
    world = json.loads((tiny_world / "world.json").read_text())
    assert world["seed"] == 0 and world["config"] == tiny_config().to_dict()
    assert {s["split"] for s in world["scenes"]} == {"train", "val", "test"}


def test_every_split_non_empty_from_three_scenes():
    for n in range(3, 40):
        for train, val in ((0.6, 0.2), (0.9, 0.05), (0.0, 0.0), (1.0, 0.0)):
            cfg = SynthConfig(scenes=n, train_fraction=train, val_fraction=val)
            splits = assign_splits(n, cfg, np.random.default_rng(n))
            assert {"train", "val", "test"} <= set(splits), (n, train, val)
            if n >= 20 and (train, val) == (0.6, 0.2):
                assert abs(splits.count("train") - 0.6 * n) <= 1


def test_room_types_recur():
    n = len(ROOM_TYPES)
    plans = plan_world(SynthConfig(scenes=2 * n))
    types = [p.room_type for p in plans]
    assert all(types.count(t) == 2 for t in set(types)) and len(set(types)) == n


@pytest.mark.slow
def test_rerun_skips_finished_scans_unless_overwrite(tmp_path):
    cfg = tiny_config(scenes=1, scans_per_scene=2)
    generate_world(cfg, tmp_path)
    scans = sorted((tmp_path / "scans").iterdir())
    marker = scans[0] / MARKER
    first = marker.stat().st_mtime_ns
    before = _files(tmp_path)
    (scans[1] / MARKER).unlink()  # an interrupted scan (as a kill leaves it): redone next run
    (scans[1] / IN_PROGRESS).write_text("")
    (scans[1] / "pose" / "0.txt").write_text("garbage")
    generate_world(cfg, tmp_path)
    assert marker.stat().st_mtime_ns == first  # finished scan untouched
    assert _files(tmp_path) == before  # the unfinished one regenerated identically
    generate_world(cfg, tmp_path, overwrite=True)
    assert marker.stat().st_mtime_ns != first and _files(tmp_path) == before


def test_rerun_leaves_every_file_untouched(tmp_path):
    """A finished world generated again keeps every file's bytes and mtime: the builder
    fingerprints its inputs by mtime, so a rewritten label table rebuilt every scan (bench)."""
    cfg = tiny_config(scenes=1, scans_per_scene=1)
    generate_world(cfg, tmp_path)
    stamps = {p: p.stat().st_mtime_ns for p in tmp_path.rglob("*") if p.is_file()}
    generate_world(cfg, tmp_path)
    assert {p: p.stat().st_mtime_ns for p in tmp_path.rglob("*") if p.is_file()} == stamps


def test_cli_generates_a_world(tmp_path):
    out = tmp_path / "w"
    sets = ["scenes=1", "scans_per_scene=1", "seed=3", "depth_width=40", "depth_height=30",
            "color_width=48", "color_height=36", "frames_per_scan=40", "export_frame_skip=20",
            "mesh_spacing_m=0.1", "format=both", "scan_length_spread=0"]  # fmt: skip
    rc = cli_main(["synth", "--out", str(out), *(w for s in sets for w in ("--set", s))])
    assert rc == 0
    scan = ScanNetRoot(out).scan("scene0000_00")
    assert scan.frame_ids() == [0, 20] and scan.sens_path.is_file()
    assert (scan.depth_intrinsics.width, scan.color_intrinsics.width) == (40, 48)
    world = json.loads((out / "world.json").read_text())
    assert world["seed"] == 3 and world["config"]["format"] == "both"


def test_cli_rejects_bad_values(tmp_path, capsys):
    assert cli_main(["synth", "--out", str(tmp_path), "--set", "depth_width=4"]) == 1
    assert "depth_width must be at least 8 pixels" in capsys.readouterr().err
    assert cli_main(["synth", "--out", str(tmp_path), "--set", "scenes=0"]) == 1
    assert "need scenes >= 1" in capsys.readouterr().err


def test_job_folders():
    assert ScanJob("scene0001_00", 1, 0, "office", "test").folder == "scans_test"
    assert ScanJob("scene0001_00", 1, 0, "office", "val").folder == "scans"


def test_never_replaces_folders_it_did_not_write(tmp_path):
    foreign = tmp_path / "scans" / "scene0000_00"
    foreign.mkdir(parents=True)
    (foreign / "scene0000_00.sens").write_bytes(b"a real scan")
    with pytest.raises(FileExistsError, match="not written by cgisnet synth"):
        generate_world(tiny_config(scenes=1, scans_per_scene=1), tmp_path, overwrite=True)
    assert (foreign / "scene0000_00.sens").read_bytes() == b"a real scan"


@pytest.mark.slow
def test_another_config_regenerates_and_stale_scans_are_reported(tmp_path, caplog):
    generate_world(tiny_config(scenes=1, scans_per_scene=2), tmp_path)
    pose = (tmp_path / "scans" / "scene0000_00" / "pose" / "0.txt").read_text()
    generate_world(tiny_config(scenes=1, scans_per_scene=1, seed=4), tmp_path)
    assert (tmp_path / "scans" / "scene0000_00" / "pose" / "0.txt").read_text() != pose
    assert "scene0000_01 is not part of this world" in caplog.text
    assert read_split(tmp_path / "scannetv2_train.txt") == ["scene0000_00"]
    generate_world(tiny_config(scenes=1, scans_per_scene=1, seed=4), tmp_path, overwrite=True)
    assert not (tmp_path / "scans" / "scene0000_01").exists()
