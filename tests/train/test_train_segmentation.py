"""Stage 1: exact resume, what a run writes, checkpoints that rebuild the network, metrics
against plain loops, the CLI."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from dataclasses import replace

import numpy as np
import pytest
import torch

from cgisnet.data.batch import collate_clouds
from cgisnet.data.clouds import SegmentationClouds
from cgisnet.data.inputs import InputPipeline
from cgisnet.io.config import config_to_dict
from cgisnet.io.errors import ConfigError
from cgisnet.io.manifest import Manifest
from cgisnet.methods.cgisnet.stage1 import PRESETS, train_segmentation
from cgisnet.methods.cgisnet.stage1_metrics import chance_levels, iou_metrics, per_class_iou
from cgisnet.models.checkpoint import load_checkpoint, load_kpfcnn
from cgisnet.train.batches import epoch_batches

# The small network on few points, 3 steps of ~2 clouds per epoch: seconds per epoch.
_SMALL = PRESETS["small"]
CFG = replace(
    _SMALL,
    network=replace(_SMALL.network, seed=5),
    input=replace(_SMALL.input, max_points=400, seed=5),
    batches=replace(_SMALL.batches, epoch_steps=3, batch_num=2.0, calibration_clouds=8),
    loop=replace(_SMALL.loop, epochs=3, num_workers=0, seed=5),
)
EPOCHS = CFG.loop.epochs


def with_epochs(cfg, epochs):
    return replace(cfg, loop=replace(cfg.loop, epochs=epochs))


# A training process of its own (so it can be killed with SIGKILL).
TRAIN_SCRIPT = """
import json, sys
from cgisnet.io.config import config_from_dict
from cgisnet.methods.cgisnet.stage1 import SegmentationConfig, train_segmentation
cfg = config_from_dict(SegmentationConfig, json.loads(sys.argv[1]))
train_segmentation(sys.argv[2], sys.argv[3], cfg, "cpu")
"""


@pytest.fixture(scope="module")
def build(tiny_build):
    return tiny_build


@pytest.fixture(scope="module")
def full_run(build, tmp_path_factory):
    out = tmp_path_factory.mktemp("seg_full")
    return out, train_segmentation(build, out, CFG, "cpu", resume=False)


def read_records(run_dir):
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


def assert_same_run(full_dir, resumed_dir):
    """Bit-identical weights, optimiser and scheduler state, and the same metrics log."""
    full, resumed = load_checkpoint(full_dir / "last.pt"), load_checkpoint(resumed_dir / "last.pt")
    assert full["epoch"] == resumed["epoch"] == EPOCHS
    assert full["model"].keys() == resumed["model"].keys()
    for key, value in full["model"].items():
        assert torch.equal(value, resumed["model"][key]), key
    opt_full, opt_resumed = full["optimizer"]["state"], resumed["optimizer"]["state"]
    assert opt_full.keys() == opt_resumed.keys()
    for k in opt_full:
        assert torch.equal(opt_full[k]["momentum_buffer"], opt_resumed[k]["momentum_buffer"])
    assert full["scheduler"] == resumed["scheduler"]
    records, want = read_records(resumed_dir), read_records(full_dir)
    assert [r["epoch"] for r in records] == list(range(1, EPOCHS + 1))
    for key in ("val_miou", "train_loss", "val_confusion"):
        assert [r[key] for r in records] == [r[key] for r in want], key


@pytest.mark.slow
def test_stopped_and_resumed_run_ends_with_identical_weights(build, full_run, tmp_path):
    # First half, then a new call resuming from last.pt (global RNG disturbed in between).
    train_segmentation(build, tmp_path, with_epochs(CFG, 1), "cpu")
    torch.rand(11)
    np.random.default_rng().random()
    # What a kill between logging an epoch and checkpointing it leaves behind.
    with open(tmp_path / "metrics.jsonl", "a") as f:
        f.write(json.dumps({"epoch": 2, "val_miou": -1.0}) + "\n")
    summary = train_segmentation(build, tmp_path, CFG, "cpu")
    assert summary["epochs"] == EPOCHS
    assert_same_run(full_run[0], tmp_path)


@pytest.mark.slow
def test_sigkilled_run_resumes_to_identical_weights(build, full_run, tmp_path):
    args = [sys.executable, "-c", TRAIN_SCRIPT, json.dumps(config_to_dict(CFG)), str(build),
            str(tmp_path)]  # fmt: skip
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while proc.poll() is None and not (tmp_path / "last.pt").exists():
        assert time.monotonic() < deadline, "the training process wrote no checkpoint"
        time.sleep(0.02)
    proc.kill()  # SIGKILL, in epoch 2: epoch 1's checkpoint has just appeared
    proc.wait()
    assert 1 <= load_checkpoint(tmp_path / "last.pt")["epoch"] < EPOCHS
    train_segmentation(build, tmp_path, CFG, "cpu")
    assert_same_run(full_run[0], tmp_path)


@pytest.mark.slow
def test_run_writes_checkpoints_plots_and_a_rebuildable_network(build, full_run):
    out, summary = full_run
    names = ("last.pt", "best.pt", "metrics.jsonl", "curves.png", "confusion.png", "config.json",
             "summary.json")  # fmt: skip
    for name in names:
        assert (out / name).is_file(), name
    assert not list(out.glob(".*tmp*"))
    state = load_checkpoint(out / "last.pt")
    assert {"model", "optimizer", "scheduler", "rng", "epoch", "kpconv_config"} <= state.keys()
    assert state["config"]["optimiser"]["lr"] == CFG.optimiser.lr
    assert state["config"]["optimiser"]["momentum"] == 0.98
    # The calibrated neighbour limits travel in the checkpoint; load_kpfcnn rebuilds the net.
    model, net, _ = load_kpfcnn(out / "last.pt")
    assert (
        net.neighbor_limits is not None and list(net.neighbor_limits) == summary["neighbor_limits"]
    )
    assert summary["max_in_points"] == 400 and summary["epochs"] == EPOCHS
    manifest = Manifest.read(build)
    pipeline = InputPipeline(CFG.input, net.first_subsampling_dl_m, manifest.grid_m)
    sample = SegmentationClouds(manifest, manifest.split_keyframes("val"), pipeline)[0]
    with torch.no_grad():
        logits = model(collate_clouds([sample], net.pyramid()))
    assert logits.shape == (len(sample.xyz), 20) and torch.isfinite(logits).all()
    records = read_records(out)
    assert records[-1]["train_ce"] < records[0]["train_ce"]  # it learns something
    best = max(records, key=lambda r: r["val_miou"])
    assert load_checkpoint(out / "best.pt")["epoch"] == best["epoch"] == summary["best_epoch"]
    lrs = [r["lr"] for r in records]
    opt = CFG.optimiser
    np.testing.assert_allclose(lrs, [opt.lr * opt.lr_decay_per_epoch**e for e in range(EPOCHS)])
    assert set(records[0]["val_iou"]) >= {"wall", "floor", "otherfurniture"}
    assert summary["chance"]["classes_present"] == records[0]["val_classes_present"]
    run_config = json.loads((out / "config.json").read_text())
    assert run_config["calibration"]["neighbor_limits"] == summary["neighbor_limits"]
    assert run_config["config"] == config_to_dict(CFG)  # re-runnable with --config
    assert json.loads((out / "summary.json").read_text())["best_epoch"] == summary["best_epoch"]


@pytest.mark.slow
def test_resume_with_other_settings_is_refused(build, full_run):
    out, _ = full_run
    other = replace(with_epochs(CFG, EPOCHS + 1), optimiser=replace(CFG.optimiser, lr=0.5))
    with pytest.raises(ConfigError, match=r"optimiser\.lr"):
        train_segmentation(build, out, other, "cpu")


def test_epoch_batches_are_seeded_and_sharded():
    sizes = np.arange(1, 31) * 10
    one = epoch_batches(sizes, 60, seed=1, epoch=3, steps=7)
    assert len(one) == 7 and one == epoch_batches(sizes, 60, seed=1, epoch=3, steps=7)
    assert one != epoch_batches(sizes, 60, seed=1, epoch=4, steps=7)
    ranks = [epoch_batches(sizes, 60, 1, 3, 7, world_size=2, rank=r) for r in (0, 1)]
    both = epoch_batches(sizes, 60, 1, 3, 14)
    assert ranks[0] == both[0::2] and ranks[1] == both[1::2]
    full = epoch_batches(sizes, 60, 1, 0, None)
    assert sorted(i for b in full for i in b) == list(range(30))  # one pass, every cloud once


def reference_iou(conf):
    out = []
    for c in range(len(conf)):
        tp = conf[c][c]
        fp = sum(conf[r][c] for r in range(len(conf))) - tp
        fn = sum(conf[c]) - tp
        out.append(float("nan") if sum(conf[c]) == 0 else tp / (tp + fp + fn))
    return out


def test_iou_and_chance_levels_against_loops_and_simulation():
    rng = np.random.default_rng(0)
    conf = rng.integers(0, 50, (20, 20))
    conf[[3, 7]] = 0  # two classes absent from the ground truth
    np.testing.assert_allclose(per_class_iou(conf), reference_iou(conf.tolist()), equal_nan=True)
    metrics = iou_metrics(conf)
    assert metrics["val_iou"]["cabinet"] is not None and metrics["val_iou"]["bed"] is None
    present = [v for v in reference_iou(conf.tolist()) if not np.isnan(v)]
    assert metrics["val_miou"] == pytest.approx(np.mean(present))
    assert metrics["val_classes_present"] == 18

    labels = rng.choice(5, size=200_000, p=[0.5, 0.2, 0.15, 0.1, 0.05])
    counts = np.bincount(labels, minlength=20)
    chance = chance_levels(counts, 20)

    def simulated(pred):
        return iou_metrics(np.bincount(labels * 20 + pred, minlength=400).reshape(20, 20))[
            "val_miou"
        ]

    assert simulated(np.zeros_like(labels)) == pytest.approx(chance["majority"])
    assert simulated(rng.integers(0, 20, len(labels))) == pytest.approx(
        chance["uniform_all"], rel=0.02
    )
    assert simulated(rng.integers(0, 5, len(labels))) == pytest.approx(
        chance["uniform_present"], rel=0.02
    )
    prior = rng.choice(20, size=len(labels), p=counts / counts.sum())
    assert simulated(prior) == pytest.approx(chance["prior"], rel=0.02)


@pytest.mark.slow
def test_cli_trains_and_resumes(build, tmp_path):
    from cgisnet.cli import main

    args = ["train-segmentation", "--dataset", str(build), "--out", str(tmp_path), "--device",
            "cpu", "--set", "batches.epoch_steps=1", "--set", "loop.seed=2", "--quiet"]  # fmt: skip
    assert main([*args, "--set", "loop.epochs=1"]) == 0
    assert load_checkpoint(tmp_path / "last.pt")["epoch"] == 1
    assert main([*args, "--set", "loop.epochs=2"]) == 0
    assert load_checkpoint(tmp_path / "last.pt")["epoch"] == 2
    assert len((tmp_path / "metrics.jsonl").read_text().splitlines()) == 2
