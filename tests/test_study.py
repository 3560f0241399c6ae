"""`cgisnet study` (the data-scaling study) on a tiny world: every size, the shared stage 1, the
fixed val and test rooms, the ablation at the largest size, the document, and a resumed run that
redoes nothing."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

from cgisnet.data.tuple_config import TupleConfig
from cgisnet.io.manifest import Manifest
from cgisnet.methods.cgisnet.presets import PRESETS as PLACE
from cgisnet.methods.cgisnet.stage1_presets import PRESETS as SEGMENTATION
from cgisnet.pipeline.config import PipelineConfig
from cgisnet.pipeline.run import UNUSED_SPLIT, train_subset
from cgisnet.pipeline.study import StudyConfig, run_study, size_folder
from cgisnet.report.write import ReportConfig
from cgisnet.synth.presets import tiny_config
from cgisnet.train.loop import LoopConfig


@pytest.fixture
def tiny_presets(monkeypatch):
    small = SEGMENTATION["small"]
    monkeypatch.setitem(SEGMENTATION, "tiny", replace(
        small, batches=replace(small.batches, epoch_steps=2, calibration_clouds=10),
        loop=LoopConfig(epochs=1, num_workers=0),
    ))  # fmt: skip
    monkeypatch.setitem(PLACE, "tiny", replace(PLACE["demo"], name="CGiS-Net (tiny)",
        tuples=TupleConfig(), max_tuples_per_epoch=8, loop=LoopConfig(epochs=1)))  # fmt: skip
    monkeypatch.setitem(PLACE, "tiny_no_geometry", replace(PLACE["tiny"],
        name="CGiS-Net (tiny, w/o geometry)", head=replace(PLACE["tiny"].head, levels=(2, 3, 4))))  # fmt: skip


def test_train_subset_keeps_the_first_rooms_and_every_val_and_test_scan(tmp_path):
    from cgisnet.synth import generate_world

    world = tmp_path / "w"
    generate_world(tiny_config(scenes=6, frames_per_scan=40), world)
    splits, left_out = train_subset(world, 2)
    assert splits == ["train", "val", "test"]
    train = json.loads((world / "world.json").read_text())
    rooms = sorted({s["scene_id"] for s in train["scenes"] if s["split"] == "train"})
    assert rooms[2:] and all(scan.rsplit("_", 1)[0] in rooms[2:] for scan in left_out)
    assert set(left_out.values()) == {UNUSED_SPLIT}
    with pytest.raises(Exception, match="train rooms"):
        train_subset(world, 99)
    assert train_subset(world, None) == (None, {})


@pytest.mark.slow
def test_study_runs_every_size_on_fixed_val_and_test_rooms_and_resumes(tmp_path, tiny_presets):
    run = PipelineConfig(
        workers=1, device="cpu", stage1_preset="tiny", stage2_preset="tiny",
        no_semantics_preset=None, baselines=(), splits=("test", "val", "train"),
        report=ReportConfig(thumbnail_limit=2), title="study",
    )  # fmt: skip
    cfg = StudyConfig(
        world=tiny_config(scenes=8), train_rooms=(3, 4), run=run,
        ablations=("tiny_no_geometry",), results_md=tmp_path / "docs" / "results.md",
        transfer_world=tiny_config(scenes=3, seed=5),
    )  # fmt: skip
    out = tmp_path / "study"
    record = run_study(cfg, out)
    assert set(record["sizes"]) == {"3", "4"}
    small, large = (Manifest.read(size_folder(out, n) / "scannetpr") for n in (3, 4))
    for split in ("val", "test"):  # the same val and test keyframes at every size
        assert [k.id for k in small.split_keyframes(split)] == [
            k.id for k in large.split_keyframes(split)
        ]
    rooms = {n: {k.scene for k in m.split_keyframes("train")} for n, m in ((3, small), (4, large))}
    assert len(rooms[3]) == 3 and len(rooms[4]) == 4 and rooms[3] < rooms[4]
    # stage 1 is trained once, at the largest size, and serves the smaller one
    assert (size_folder(out, 4) / "runs" / "stage1" / "best.pt").is_file()
    assert not (size_folder(out, 3) / "runs" / "stage1").exists()
    assert "tiny_no_geometry" in record["sizes"]["4"]["results"]["test"]
    assert set(record["transfer"]) == {"unseen world (seed 5)"}
    doc = cfg.results_md.read_text()
    for text in ("Recall@1 against train rooms", "| 3 |", "| 4 |", "histogram", "unseen world"):
        assert text in doc
    assert (tmp_path / "docs" / "images" / "scaling_recall.png").read_bytes()[:4] == b"\x89PNG"
    stamps = {p: p.stat().st_mtime_ns for p in out.rglob("*.json") if "results" in p.parts}
    again = run_study(cfg, out)  # every step finds its output: results are not recomputed
    assert again["sizes"]["3"]["results"] == record["sizes"]["3"]["results"]
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
