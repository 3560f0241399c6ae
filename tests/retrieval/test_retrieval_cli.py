"""`cgisnet extract`, `cgisnet evaluate` and `cgisnet query` end to end on a built tiny world."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cgisnet.cli import main
from cgisnet.io.manifest import Manifest
from cgisnet.retrieval.database import PlaceDatabase
from cgisnet.retrieval.results import read_results, stable_part


@pytest.fixture(scope="module")
def built(tiny_build):
    return tiny_build


@pytest.fixture(scope="module")
def saved(built, tmp_path_factory):
    """`cgisnet extract --database` of the test split with the histogram method."""
    out = tmp_path_factory.mktemp("cli_extract")
    rc = main(
        [
            "extract",
            "--dataset",
            str(built),
            "--split",
            "test",
            "--method",
            "histogram",
            "--out",
            str(out / "test.npz"),
            "--database",
            str(out / "db"),
            "--no-progress",
        ]
    )
    assert rc == 0
    return out


def truth(built, split="test"):
    return json.loads((built / "eval" / f"{split}.json").read_text())


def evaluate(built, out, *extra):
    return main(["evaluate", "--dataset", str(built), "--out", str(out), "--no-progress", *extra])


@pytest.mark.parametrize("method", ["random", "histogram"])
def test_evaluate_writes_the_protocol_and_repeats_exactly(method, built, tmp_path, capsys):
    assert evaluate(built, tmp_path / "a.json", "--split", "test", "--method", method) == 0
    line = capsys.readouterr().out
    assert f"{method} on test: R@1 " in line and "R@3 " in line and str(tmp_path / "a.json") in line
    res = read_results(tmp_path / "a.json")  # validates the layout
    gt = truth(built)
    assert res["method"] == method
    assert res["counts"]["database"] == res["dataset"]["database"] == len(gt["database"])
    assert res["counts"]["queries"] == len(gt["queries"]) == len(res["queries"])
    assert f"({len(gt['database'])} database, {len(gt['queries'])} queries)" in line
    assert [q["id"] for q in res["queries"]] == [q["id"] for q in gt["queries"]]
    assert {k for k, v in res["keyframes"].items() if v["database"]} == set(gt["database"])
    assert set(res["recall_at_k"]) == {"1", "2", "3", "5", "10", "25"}
    assert all(0.0 <= v <= 1.0 for v in res["recall_at_k"].values())
    assert res["recall_at_k"]["25"] == 1.0  # every query is answerable and all 3 entries are ranked
    assert res["config"]["describer"]["method"] == method
    assert set(res["timing"]) >= {"descriptor_s_per_query", "search_s_per_query"}
    assert res["memory"]["peak_rss_mib"] > 0
    assert evaluate(built, tmp_path / "b.json", "--split", "test", "--method", method) == 0
    assert stable_part(read_results(tmp_path / "b.json")) == stable_part(res)


def test_evaluate_reuses_saved_descriptors(built, saved, tmp_path, capsys):
    assert evaluate(built, tmp_path / "direct.json", "--method", "histogram", "--name", "hist") == 0
    assert evaluate(built, tmp_path / "reuse.json", "--descriptors", str(saved / "test.npz")) == 0
    direct, reuse = (read_results(tmp_path / f) for f in ("direct.json", "reuse.json"))
    assert direct["method"] == "hist" and reuse["method"] == "histogram"
    for key in ("recall_at_k", "queries", "per_scene", "top1", "counts"):
        assert direct[key] == reuse[key]
    # the saved descriptors do not cover another split
    assert (
        evaluate(
            built, tmp_path / "x.json", "--split", "val", "--descriptors", str(saved / "test.npz")
        )
        == 1
    )
    assert "missing" in capsys.readouterr().err


def test_extract_saves_descriptors_and_the_evaluation_database(built, saved, tmp_path):
    with np.load(saved / "test.npz", allow_pickle=False) as raw:
        keys, x = list(raw["keys"]), raw["descriptors"]
    manifest = Manifest.read(built).doc
    assert keys == [kf["id"] for kf in manifest["keyframes"] if kf["split"] == "test"]
    db = PlaceDatabase.load(saved / "db")
    gt = truth(built)
    assert len(db) == len(gt["database"])
    meta = [db.metadata(i) for i in range(len(db))]
    assert [m["key"] for m in meta] == gt["database"]
    for m in meta:
        assert {"key", "scan", "scene", "frame", "centroid_world", "cloud", "method"} <= set(m)
        assert m["method"] == "histogram" and m["key"] == f"{m['scan']}/{m['frame']}"
    # the database holds exactly the saved descriptors of its keyframes
    d, i = db.search(x[[keys.index(m["key"]) for m in meta]], 1)
    assert i[:, 0].tolist() == list(range(len(db))) and np.allclose(d[:, 0], 0.0, atol=1e-3)
    rc = main(
        [
            "extract",
            "--dataset",
            str(built),
            "--split",
            "test",
            "--method",
            "random",
            "--out",
            str(tmp_path / "r.npz"),
            "--database",
            str(tmp_path / "all"),
            "--all-in-database",
            "--no-progress",
        ]
    )
    assert rc == 0 and len(PlaceDatabase.load(tmp_path / "all")) == len(keys)


def table_rows(text: str) -> list[list[str]]:
    return [
        line.split() for line in text.splitlines() if line.split() and line.split()[0].isdigit()
    ]


def test_query_clouds_returns_k_rows_and_finds_its_own_place(built, saved, capsys):
    gt = truth(built)
    own = (
        built
        / "clouds"
        / gt["database"][1].split("/")[0]
        / f"{int(gt['database'][1].split('/')[1]):06d}.ply"
    )
    other = (
        built
        / "clouds"
        / gt["queries"][0]["id"].split("/")[0]
        / f"{int(gt['queries'][0]['id'].split('/')[1]):06d}.ply"
    )
    rc = main(
        [
            "query",
            "--database",
            str(saved / "db"),
            "--method",
            "histogram",
            "--cloud",
            str(own),
            str(other),
            "-k",
            "2",
        ]
    )
    assert rc == 0
    out = capsys.readouterr().out
    assert out.count("query ") == 2
    rows = table_rows(out)
    assert len(rows) == 4 and [r[0] for r in rows] == ["1", "2", "1", "2"]
    assert rows[0][2] == gt["database"][1] and float(rows[0][1]) < 1e-3  # its own keyframe, ~0


def test_query_frames_of_a_scan_crops_like_the_builder(built, saved, tiny_world, capsys):
    key = truth(built)["database"][1]
    scan, frame = key.split("/")
    scan_dir = next(p for p in tiny_world.glob(f"*/{scan}") if p.is_dir())
    rc = main(
        [
            "query",
            "--database",
            str(saved / "db"),
            "--method",
            "histogram",
            "--scan",
            str(scan_dir),
            "--frames",
            f"{frame}:{int(frame) + 1}",
            "-k",
            "3",
        ]
    )
    assert rc == 0
    out = capsys.readouterr().out
    rows = table_rows(out)
    assert f"query {key} " in out and len(rows) == 3
    assert rows[0][2] == key and float(rows[0][1]) < 1e-3
    assert float(rows[0][-1]) < 1e-6  # place_m: the same place as that keyframe


def test_clear_errors(built, saved, tmp_path, capsys):
    ply = next((built / "clouds").rglob("*.ply"))
    assert (
        main(
            [
                "query",
                "--database",
                str(tmp_path / "nodb"),
                "--method",
                "histogram",
                "--cloud",
                str(ply),
            ]
        )
        == 1
    )
    assert "does not exist" in capsys.readouterr().err
    assert (
        main(["query", "--database", str(saved / "db"), "--method", "random", "--cloud", str(ply)])
        == 1
    )
    assert "656-d" in capsys.readouterr().err  # another method's descriptors are refused
    assert evaluate(built, tmp_path / "r.json", "--split", "nope", "--method", "random") == 1
    assert "split 'nope' is not in this build" in capsys.readouterr().err
    assert evaluate(built, tmp_path / "r.json", "--method", str(tmp_path / "missing.pt")) == 1
    assert "no such checkpoint file" in capsys.readouterr().err
    assert (
        main(
            [
                "extract",
                "--dataset",
                str(tmp_path),
                "--method",
                "random",
                "--out",
                str(tmp_path / "x.npz"),
            ]
        )
        == 1
    )
    assert "manifest.json: no such file" in capsys.readouterr().err
    assert evaluate(built, tmp_path / "r.json") == 1  # neither --method nor --descriptors
    assert "give --method or --descriptors" in capsys.readouterr().err
    assert evaluate(built, tmp_path / "r.json", "--method", "random", "--set", "batch=3") == 1
    assert "has no field 'batch'" in capsys.readouterr().err
    assert not (tmp_path / "r.json").exists()
