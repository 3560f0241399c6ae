"""`cgisnet.pipeline` (what `cgisnet demo` and `cgisnet bench` run) on a tiny world given as
`--scans`: every step, the results document, and a second run that reuses what the first made."""

from __future__ import annotations

from dataclasses import replace

import pytest

from cgisnet.methods.cgisnet.presets import PRESETS as PLACE
from cgisnet.methods.cgisnet.stage1_presets import PRESETS as SEGMENTATION
from cgisnet.pipeline.config import PipelineConfig
from cgisnet.pipeline.run import run_pipeline
from cgisnet.retrieval.results import read_results
from cgisnet.train.loop import LoopConfig


@pytest.fixture
def tiny_presets(monkeypatch):
    small = SEGMENTATION["small"]
    monkeypatch.setitem(SEGMENTATION, "tiny", replace(
        small, batches=replace(small.batches, epoch_steps=2, calibration_clouds=10),
        loop=LoopConfig(epochs=1, num_workers=0),
    ))  # fmt: skip
    monkeypatch.setitem(PLACE, "tiny", replace(PLACE["demo"], name="CGiS-Net (tiny)",
        max_tuples_per_epoch=8, loop=LoopConfig(epochs=1)))  # fmt: skip
    monkeypatch.setitem(PLACE, "tiny_no_semantics", replace(PLACE["demo_no_semantics"],
        name="CGiS-Net (tiny, w/o semantics)", max_tuples_per_epoch=4, loop=LoopConfig(epochs=1)))  # fmt: skip


@pytest.mark.slow
def test_pipeline_on_given_scans_writes_results_doc_and_is_idempotent(tmp_path, tiny_presets):
    from cgisnet.synth import generate_world
    from cgisnet.synth.presets import tiny_config

    world = tmp_path / "scans"
    generate_world(tiny_config(scenes=5), world)  # 3 train scenes: negatives from 2 others
    cfg = PipelineConfig(workers=1, device="cpu", stage1_preset="tiny", stage2_preset="tiny",
                         no_semantics_preset="tiny_no_semantics",
                         baselines=("sift_bow:tiny", "pointnetvlad:tiny"),
                         splits=("test", "train"),
                         results_md=tmp_path / "docs" / "results.md", title="bench")  # fmt: skip
    out = tmp_path / "bench"
    first = run_pipeline(cfg, out, world)
    assert not (out / "world").exists()  # the given scans were used, nothing generated
    assert set(first["results"]) == {"test", "train"}
    methods = {"cgisnet", "no_semantics", "sift_bow", "pointnetvlad", "histogram", "random"}
    assert set(first["results"]["train"]) == methods
    doc = cfg.results_md.read_text()
    for heading in ("### test split", "### train split", "## Why top-1 retrievals failed",
                    "## Learning curves", "## Reading"):  # fmt: skip
        assert heading in doc
    assert "CGiS-Net (tiny)" in doc and "rescan of the right room" in doc
    assert (tmp_path / "docs" / "images" / "bench_curves.png").read_bytes()[:4] == b"\x89PNG"
    recalls = {m: read_results(p)["recall_at_k"] for m, p in first["results"]["train"].items()}
    vocabulary_mtime = (out / "runs" / "sift_bow" / "vocabulary.npz").stat().st_mtime_ns
    report = (out / "report" / "report.md").read_text()
    assert "SIFT + BoW" in report and "PointNetVLAD (ours:" in report
    second = run_pipeline(cfg, out, world)  # every step finds its output and reuses it
    again = {m: read_results(p)["recall_at_k"] for m, p in second["results"]["train"].items()}
    assert again == recalls
    vocabulary = out / "runs" / "sift_bow" / "vocabulary.npz"
    assert vocabulary.stat().st_mtime_ns == vocabulary_mtime  # kept, not learnt again
    assert second["seconds"]["stage 1 (segmentation)"] < first["seconds"]["stage 1 (segmentation)"]


def test_pipeline_refuses_unknown_presets_and_missing_scans(tmp_path):
    from cgisnet.io.errors import ConfigError

    with pytest.raises(ConfigError, match="unknown stage-2 preset 'nope'"):
        run_pipeline(PipelineConfig(stage2_preset="nope"), tmp_path)
    with pytest.raises(ConfigError, match="not a folder"):
        run_pipeline(PipelineConfig(), tmp_path, tmp_path / "missing")
    with pytest.raises(ConfigError, match="unknown method 'pointnet'"):
        run_pipeline(PipelineConfig(baselines=("pointnet:demo",)), tmp_path)
    with pytest.raises(ConfigError, match="unknown pointnetvlad preset 'huge'"):
        run_pipeline(PipelineConfig(baselines=("pointnetvlad:huge",)), tmp_path)
    with pytest.raises(ConfigError, match="histogram is not a trained baseline"):
        run_pipeline(PipelineConfig(baselines=("histogram",)), tmp_path)


def test_the_build_makes_only_the_point_clouds_the_requested_baselines_read():
    from cgisnet.pipeline.training import baseline_inputs

    assert baseline_inputs({}) == set()
    assert baseline_inputs({"pointnetvlad": "tiny"}) == {"clouds"}
    assert baseline_inputs({"pointnetvlad": "paper"}) == {"points4096"}
    both = baseline_inputs({"pointnetvlad": "paper", "dh3d": "paper"})
    assert both == {"points4096", "points8192"}
