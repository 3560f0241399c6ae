"""The calibration table (`cgisnet.scannetpr.stats`): its figures equal a count made by hand
from the artifacts, the build writes it, a re-run leaves it alone."""

from __future__ import annotations

import json
import shutil
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from plyfile import PlyData

from cgisnet.io.labels import BENCHMARK_CLASS_NAMES, BENCHMARK_NYU40_IDS
from cgisnet.scannetpr import BuildConfig, run_build
from cgisnet.scannetpr.stats import SCANNETPR, dataset_stats, stats_markdown, write_stats


def _hand_count(build: Path) -> dict:
    """Every figure counted from the JSON files and the PLYs directly (no cgisnet reader)."""
    doc = json.loads((build / "manifest.json").read_text())
    out = {}
    for split, scans in doc["splits"].items():
        kfs = [k for k in doc["keyframes"] if k["split"] == split]
        per_scan = [sum(k["scan"] == s for k in kfs) for s in scans]
        rooms = {doc["scans"][s]["scene"] for s in scans}
        truth = json.loads((build / doc["eval"][split]).read_text())
        db = [sum(i.startswith(s + "/") for i in truth["database"]) for s in scans]
        bins = Counter()
        for k in kfs:
            n = k["num_points"]
            bins["<5000" if n < 5000 else ">=9000" if n >= 9000 else "mid"] += 1
        labels = Counter()
        for k in kfs:
            labels.update(PlyData.read(str(build / k["cloud"]))["vertex"]["label"].tolist())
        out[split] = {
            "rooms": len(rooms), "scans": len(scans), "keyframes": len(kfs),
            "kf": (min(per_scan), sum(per_scan) / len(scans), max(per_scan)),
            "db_per_scan": sum(db) / len(scans),
            "q_per_db": len(truth["queries"]) / len(truth["database"]),
            "bins": bins, "labels": labels, "points": sum(labels.values()),
        }  # fmt: skip
    return out


def test_stats_equal_a_hand_count(tiny_build):
    stats = dataset_stats(tiny_build)
    hand = _hand_count(tiny_build)
    assert set(stats["splits"]) == set(hand) == {"train", "val", "test"}
    for split, want in hand.items():
        got = stats["splits"][split]
        assert (got["rooms"], got["scans"], got["keyframes"]) == (
            want["rooms"], want["scans"], want["keyframes"],
        )  # fmt: skip
        assert got["scans_per_room"] == want["scans"] / want["rooms"]
        kps = got["keyframes_per_scan"]
        assert (kps["min"], kps["mean"], kps["max"]) == pytest.approx(want["kf"])
        assert got["database_per_scan"] == pytest.approx(want["db_per_scan"])
        assert got["queries_per_database_entry"] == pytest.approx(want["q_per_db"])
        points = got["points"]
        assert points["clouds"] == want["keyframes"]
        assert points["counts"]["<5000"] == want["bins"]["<5000"]
        assert points["counts"][">=9000"] == want["bins"][">=9000"]
        assert sum(points["shares"].values()) == pytest.approx(1.0)
        classes = got["classes"]
        assert classes["points"] == want["points"]
        for nyu40, name in zip(BENCHMARK_NYU40_IDS, BENCHMARK_CLASS_NAMES, strict=True):
            assert classes["count"][name] == want["labels"][nyu40], (split, name)
        assert classes["count"]["ignored"] == want["labels"][0]
    # the tiny world's test split is unannotated: every point ignored
    assert stats["splits"]["test"]["classes"]["share"]["ignored"] == 1.0
    assert stats["splits"]["train"]["classes"]["share"]["wall"] > 0


def test_stats_count_the_worlds_shared_colour_schemes(tiny_build, tiny_world):
    world = json.loads((tiny_world / "world.json").read_text())
    scheme = {s["scene_id"]: (s["room_type"], s["style"]) for s in world["scenes"]}
    test_rooms = [s["scene_id"] for s in world["scenes"] if s["split"] == "test"]
    shared = sum(list(scheme.values()).count(scheme[s]) > 1 for s in test_rooms)
    got = dataset_stats(tiny_build)["world"]
    assert got["test_rooms"] == len(test_rooms) == 1
    assert got["test_rooms_sharing_with_any_room"] == shared
    assert got["test_rooms_sharing_with_a_test_room"] == 0  # one test room
    assert got["eval_rescans"] is True  # the tiny world keeps a rescan in val and test
    assert Path(got["path"]) == (tiny_world / "world.json").resolve()


def test_the_build_writes_the_table_and_a_rerun_leaves_it(tiny_build, tmp_path):
    stats = json.loads((tiny_build / "stats.json").read_text())
    assert stats == json.loads(json.dumps(dataset_stats(tiny_build)))
    table = (tiny_build / "stats.md").read_text()
    assert table == stats_markdown(stats)
    assert "| rooms (scenes) |" in table and "| 565 | 142 | 100 |" in table
    assert "| keyframes per scan, min |" in table and "| 6 |" in table
    out = tmp_path / "copy"
    shutil.copytree(tiny_build, out)
    mtimes = {p: p.stat().st_mtime_ns for p in (out / "stats.json", out / "stats.md")}
    assert write_stats(out) == stats
    assert {p: p.stat().st_mtime_ns for p in mtimes} == mtimes


def test_scans_without_a_world_have_no_world_figures(mini_world, tmp_path):
    run_build(mini_world, tmp_path / "out", BuildConfig(), progress=False)
    stats = json.loads((tmp_path / "out" / "stats.json").read_text())
    assert stats["world"] is None and stats["splits"]["train"]["scans"] == 2
    assert stats["splits"]["train"]["rooms_with_scans"] == {"2": 1}
    assert "Synthetic world" not in (tmp_path / "out" / "stats.md").read_text()


def test_published_figures_are_scannetprs():
    test = SCANNETPR["test"]
    assert (test["rooms"], test["scans"], test["keyframes"]) == (100, 100, 3608)
    assert test["database"] + test["queries"] == test["keyframes"]
    assert round(test["queries"] / test["database"], 1) == 14.3
    assert [SCANNETPR[s]["scans"] for s in ("train", "val", "test")] == [1201, 312, 100]
    assert np.isclose(test["keyframes"] / test["scans"], test["keyframes_per_scan"]["mean"])
