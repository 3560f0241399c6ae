"""Re-ranking on real pixels: the HoloLens office sequence (../shared/data/hololens-office)
imported, built, and its queries re-ranked and posed (skipped when ../shared is absent)."""

from __future__ import annotations

import pytest

from cgisnet.methods.rerank_evaluation import evaluate_reranked
from cgisnet.registration.config import RerankConfig
from cgisnet.retrieval.evaluate import EvaluateConfig
from cgisnet.scannetpr import BuildConfig, run_build

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def hololens_build(hololens_office, tmp_path_factory):
    rgbd = pytest.importorskip("cgisnet.rgbd", reason="cgisnet.rgbd (the importer) is not there")
    scans = tmp_path_factory.mktemp("hololens_scans")
    config = rgbd.ImportConfig(frame_step=3, fusion=rgbd.FusionConfig(pixel_stride=2))
    rgbd.import_rgbd(hololens_office, scans, config, progress=False)
    out = tmp_path_factory.mktemp("hololens_build")
    run_build(scans, out, BuildConfig(frame_step=5), progress=False)
    return out


def test_hololens_queries_are_reranked_and_posed(hololens_build, tmp_path):
    # one sequence, all "test": no val split to learn the threshold on, so it is given
    cfg = EvaluateConfig(rerank=RerankConfig(k=4, trusted_score=20.0))
    results = evaluate_reranked(
        hololens_build, "test", "histogram", tmp_path / "r.json", cfg, progress=False
    )
    rr = results["rerank"]
    assert rr["trusted"]["source"] == "config"
    retrieved = {q["id"]: q["retrieved"] for q in results["queries"]}
    assert all(sorted(q["reranked"]) == sorted(retrieved[q["id"]]) for q in rr["queries"])
    pose = rr["pose"]
    assert pose["correct_top1_with_pose"] >= 5
    # the real sequence: correct places are registered to within 0.5 m / 10 degrees mostly
    assert pose["within_0.5m_10deg"] >= 0.5, pose
    assert rr["recall_at_k"]["1"] >= rr["recall_at_k_before"]["1"] - 0.2
