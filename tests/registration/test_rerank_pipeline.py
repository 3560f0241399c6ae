"""Re-ranking end to end on the tiny build: `cgisnet evaluate --rerank`, the trusted-pose threshold
from val, a database saved before re-ranking, `upgrade-database`, `cgisnet query --rerank --json`."""

from __future__ import annotations

import json
import logging
from dataclasses import replace

import pytest

from cgisnet.cli import main
from cgisnet.io.errors import ConfigError
from cgisnet.io.manifest import Manifest
from cgisnet.methods.histogram import HistogramDescriptor
from cgisnet.methods.rerank_evaluation import evaluate_reranked
from cgisnet.query.database_clouds import REGISTRATION_FILE
from cgisnet.query.locate import Locator
from cgisnet.query.recognizer import PlaceRecognizer
from cgisnet.registration.config import RegistrationConfig, RerankConfig
from cgisnet.retrieval.database import PlaceDatabase
from cgisnet.retrieval.describe import describe_keyframes, read_clouds
from cgisnet.retrieval.evaluate import EvaluateConfig
from cgisnet.retrieval.extract import database_records

pytestmark = pytest.mark.slow

SMALL = RegistrationConfig(voxel_m=0.08, min_points=10)


@pytest.fixture(scope="module")
def reranked(tiny_build, tmp_path_factory):
    out = tmp_path_factory.mktemp("rerank") / "results.json"
    cfg = EvaluateConfig(rerank=RerankConfig(k=3, registration=SMALL))
    return evaluate_reranked(tiny_build, "test", "histogram", out, cfg, progress=False), out


def test_evaluation_reports_before_and_after_and_never_drops(reranked):
    results, out = reranked
    rr = json.loads(out.read_text())["rerank"]
    assert rr == results["rerank"] or rr["k"] == 3
    assert set(rr["recall_at_k_before"]) == set(rr["recall_at_k"])
    retrieved = {q["id"]: q["retrieved"] for q in results["queries"]}
    for q in rr["queries"]:
        before = retrieved[q["id"]]
        assert sorted(q["reranked"]) == sorted(before)  # a permutation: nothing dropped
        assert q["reranked"][3:] == before[3:]  # beyond K: the descriptor's order
        assert len(q["scores"]) == min(3, len(before))
        top = q["top1"]
        assert (top["pose"] is None) == (top["reason"] is not None)
    for key in ("median_t_m", "within_0.25m_5deg", "within_0.5m_10deg", "no_pose"):
        assert key in rr["pose"]


def test_trusted_threshold_comes_from_val(reranked, tiny_build, tmp_path):
    results, _ = reranked
    trusted = results["rerank"]["trusted"]
    assert trusted["source"] == "val" and trusted["queries"] > 0
    cfg = EvaluateConfig(rerank=RerankConfig(k=3, registration=SMALL))
    with pytest.raises(ConfigError, match="calibration_split"):  # val never calibrates itself
        evaluate_reranked(tiny_build, "val", "histogram", tmp_path / "r.json", cfg, progress=False)
    given = replace(cfg, rerank=replace(cfg.rerank, trusted_score=7.0))
    done = evaluate_reranked(
        tiny_build, "test", "histogram", tmp_path / "g.json", given, progress=False
    )
    assert done["rerank"]["trusted"]["source"] == "config"
    assert done["rerank"]["trusted"]["threshold"] == 7.0


@pytest.fixture
def old_database(tiny_build, tmp_path):
    """A histogram database saved the way databases were saved before re-ranking."""
    manifest = Manifest.read(tiny_build)
    kfs = manifest.require_split("test")
    x, _ = describe_keyframes(HistogramDescriptor(), manifest, kfs, progress=False)
    db = PlaceDatabase.build(x, database_records(manifest, kfs, "histogram"))
    db.save(tmp_path / "db")
    return manifest, kfs, tmp_path / "db"


def test_old_database_is_reranked_and_upgraded(old_database, caplog, capsys):
    manifest, kfs, folder = old_database
    assert not (folder / REGISTRATION_FILE).exists()
    rec = PlaceRecognizer.from_paths("histogram", folder)
    cfg = RerankConfig(k=3, registration=SMALL)
    with caplog.at_level(logging.WARNING):
        locator = Locator(rec, folder, cfg)
    assert locator.source == "computed" and "saved before re-ranking" in caplog.text
    clouds = read_clouds(manifest, kfs[:2])
    for located in locator.locate(clouds, 5):
        assert len(located.matches) == min(5, len(rec.database))
        assert sorted(located.descriptor_rank) == list(range(1, len(located.matches) + 1))
        assert (located.pose.pose is None) == (located.pose.reason is not None)
    assert (
        main(
            [
                "upgrade-database",
                "--database",
                str(folder),
                "--method",
                "histogram",
                "--set",
                "rerank.registration.voxel_m=0.08",
            ]
        )
        == 0
    )
    assert (folder / REGISTRATION_FILE).is_file()
    assert "registration keypoints" in capsys.readouterr().out
    assert Locator(rec, folder, cfg).source == "stored"


def test_query_prints_and_writes_the_pose(old_database, tmp_path, capsys):
    manifest, kfs, folder = old_database
    out = tmp_path / "poses.json"
    cloud = manifest.cloud_path(kfs[0])
    code = main(
        [
            "query",
            "--database",
            str(folder),
            "--method",
            "histogram",
            "--cloud",
            str(cloud),
            "--rerank",
            "3",
            "--json",
            str(out),
            "-k",
            "4",
            "--set",
            "rerank.registration.voxel_m=0.08",
            "--set",
            "rerank.registration.min_points=10",
        ]
    )
    assert code == 0
    printed = capsys.readouterr().out
    assert "pose" in printed and "descriptor_rank" in printed
    doc = json.loads(out.read_text())
    (q,) = doc["queries"]
    assert doc["rerank_k"] == 3 and q["key"] == str(cloud)
    assert {"pose", "registration", "score", "trusted", "reason"} <= set(q["pose"])
    assert len(q["matches"]) == min(4, doc["queries"][0]["matches"][-1]["rank"])


def test_network_features_need_cgisnet(old_database):
    _, _, folder = old_database
    rec = PlaceRecognizer.from_paths("histogram", folder)
    cfg = RerankConfig(k=3, registration=replace(SMALL, features="network"))
    with pytest.raises(ConfigError, match="CGiS-Net"):
        Locator(rec, folder, cfg)


def test_failure_browser_shows_the_registration(reranked, tmp_path):
    from cgisnet.report.html import write_query_page
    from cgisnet.report.table import table_one

    results, _ = reranked
    page = write_query_page(results, tmp_path / "page", thumbnail_limit=2)
    text = page.read_text()
    assert "Registration (re-ranking the top 3)" in text
    shown = sorted(p.name for p in (tmp_path / "page").glob("registration_*.png"))
    kinds = {"success" if q["top1"]["correct"] else "failure" for q in results["rerank"]["queries"]}
    assert shown == sorted(f"registration_{k}.png" for k in kinds)
    assert "+ re-ranking (top 3, fpfh + ransac)" in table_one([results])


def test_query_with_too_few_points_gets_no_pose(old_database, tmp_path, capsys):
    from cgisnet.io.cloud import read_cloud_ply, write_cloud_ply

    manifest, kfs, folder = old_database
    cloud = read_cloud_ply(manifest.cloud_path(kfs[0]))
    small = tmp_path / "small.ply"
    write_cloud_ply(small, cloud.xyz[:20], cloud.rgb[:20], cloud.label[:20], cloud.centroid_camera)
    out = tmp_path / "pose.json"
    assert (
        main(
            [
                "query",
                "--database",
                str(folder),
                "--method",
                "histogram",
                "--cloud",
                str(small),
                "--rerank",
                "3",
                "--json",
                str(out),
            ]
        )
        == 0
    )
    assert "pose: none (too few points" in capsys.readouterr().out
    (q,) = json.loads(out.read_text())["queries"]
    assert q["pose"]["pose"] is None and q["pose"]["trusted"] is False
    assert q["pose"]["reason"].startswith("too few points")


def test_evaluate_command_with_rerank(tiny_build, tmp_path, capsys):
    out = tmp_path / "r.json"
    code = main(
        [
            "evaluate",
            "--dataset",
            str(tiny_build),
            "--split",
            "test",
            "--method",
            "histogram",
            "--out",
            str(out),
            "--no-progress",
            "--set",
            "rerank.k=2",
            "--set",
            "rerank.registration.voxel_m=0.08",
            "--set",
            "rerank.registration.min_points=10",
        ]
    )
    assert code == 0
    printed = capsys.readouterr().out
    assert "re-ranking top 2: Recall@1" in printed and "from val" in printed
    assert json.loads(out.read_text())["rerank"]["k"] == 2
    bad = ["evaluate", "--dataset", str(tiny_build), "--out", str(out), "--method", "histogram"]
    assert main([*bad, "--rerank", "-1"]) == 1
    assert "--rerank -1: k must be in [0, 10000]" in capsys.readouterr().err
