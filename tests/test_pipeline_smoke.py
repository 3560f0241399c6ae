"""The whole pipeline, tiny: world -> build -> stage 1 -> stage 2 -> evaluate -> report."""

from __future__ import annotations

import json

import pytest

from cgisnet.cli import main


@pytest.mark.slow
def test_tiny_pipeline_end_to_end(tiny_world, tmp_path):
    # Stage 2 draws negatives from other scenes: two scenes in train with the official n* rule
    # (the intended rule needs three); one rescan each for val and test.
    build, runs, results = tmp_path / "build", tmp_path / "runs", tmp_path / "results"
    moves = ["scene0000_00=train", "scene0001_01=val"]  # train: scene0000 + scene0002
    split_of = [arg for m in moves for arg in ("--split-of", m)]
    assert main(["build", "--scans", str(tiny_world), "--out", str(build), "--no-progress",
                 *split_of]) == 0  # fmt: skip
    assert main([
        "train-segmentation", "--dataset", str(build), "--out", str(runs / "stage1"),
        "--preset", "small", "--set", "loop.epochs=1", "--set", "batches.epoch_steps=2",
        "--set", "loop.num_workers=0", "--device", "cpu", "--quiet",
    ]) == 0  # fmt: skip
    stage1 = runs / "stage1" / "best.pt"
    assert stage1.is_file()
    assert main([
        "train-place", "--dataset", str(build), "--out", str(runs / "cgisnet"), "--preset",
        "demo", "--stage1", str(stage1), "--set", "loop.epochs=1", "--set", "max_tuples_per_epoch=16",
        "--set", "tuples.other_negative=official", "--set", "tuples.rescan_negatives=2",
        "--device", "cpu", "--quiet",
    ]) == 0  # fmt: skip
    methods = {"cgisnet": str(runs / "cgisnet" / "best.pt"), "random": "random"}
    for name, spec in methods.items():
        out = results / f"{name}.json"
        code = main([
            "evaluate", "--dataset", str(build), "--split", "test", "--method", spec,
            "--out", str(out), "--no-progress", "--device", "cpu",
        ])  # fmt: skip
        assert code == 0
        recalls = json.loads(out.read_text())["recall_at_k"]
        assert recalls and all(0.0 <= r <= 1.0 for r in recalls.values())
    report = tmp_path / "report"
    assert (
        main(["report", *[str(results / f"{n}.json") for n in methods], "--out", str(report)]) == 0
    )
    assert (report / "report.md").read_text().count("|") > 10
    assert (report / "recall_at_k.png").read_bytes()[:4] == b"\x89PNG"
