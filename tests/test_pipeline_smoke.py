"""The whole pipeline, tiny: world -> build -> stage 1 -> stage 2 -> evaluate -> report."""

from __future__ import annotations

import json

from cgisnet.cli import main
from cgisnet.synth.config import tiny_config
from cgisnet.synth.world import generate_world


def test_tiny_pipeline_end_to_end(tmp_path):
    # Stage 2 draws negatives from other scenes: the train split needs >= 3 scenes.
    world = tmp_path / "world"
    generate_world(tiny_config(scenes=5, scans_per_scene=2), world)
    build, runs, results = tmp_path / "build", tmp_path / "runs", tmp_path / "results"
    assert main(["build", "--scans", str(world), "--out", str(build), "--no-progress"]) == 0
    assert main([
        "train-segmentation", "--dataset", str(build), "--out", str(runs / "stage1"),
        "--preset", "small", "--set", "loop.epochs=1", "--set", "batches.epoch_steps=2",
        "--set", "loop.num_workers=0", "--device", "cpu", "--quiet",
    ]) == 0  # fmt: skip
    stage1 = runs / "stage1" / "best.pt"
    assert stage1.is_file()
    assert main([
        "train-place", "--dataset", str(build), "--out", str(runs / "cgisnet"), "--preset",
        "demo", "--stage1", str(stage1), "--set", "loop.epochs=1", "--device", "cpu", "--quiet",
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
