"""`train-point --method minkloc3d` on the tiny synthetic world: the smoke run, the batch masks,
the augmentation, the presets and the command."""

from __future__ import annotations

import argparse
import copy
import json

import numpy as np
import pytest
import torch

pytest.importorskip("spconv")

from cgisnet.cli import train_point as cli_point
from cgisnet.cli.training import method_config
from cgisnet.data.tuples import TupleSampler
from cgisnet.io.manifest import Manifest
from cgisnet.methods.minkloc3d.augment import MinkLoc3DAugmentConfig, augment_points
from cgisnet.methods.minkloc3d.describer import MINKLOC3D_KIND
from cgisnet.methods.minkloc3d.presets import MINKLOC3D_METHOD, PRESETS, batch_masks
from cgisnet.methods.point.task import PointBaselineTask, train_point_baseline
from cgisnet.models.checkpoint import load_checkpoint
from cgisnet.retrieval.describe import describe_keyframes
from cgisnet.train.runtime import Distributed

TINY = PRESETS["tiny"]


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def build(trainable_build):
    """The shared trainable tiny build (tests/conftest.py)."""
    return trainable_build


@pytest.fixture(scope="module")
def tiny_run(build, tmp_path_factory):
    out = tmp_path_factory.mktemp("minkloc_run")
    summary = train_point_baseline(MINKLOC3D_METHOD, build, out, TINY, "cpu", progress=False)
    return out, summary


def mean_anchor_loss(task: PointBaselineTask, net: torch.nn.Module, epochs: range) -> float:
    """Mean per-anchor triplet loss of `net` (training mode, as a step sees it) on the batches
    of the given epochs, without changing `net` or the task."""
    original, task.net = task.net, copy.deepcopy(net).train()
    losses = []
    try:
        with torch.no_grad():
            for epoch in epochs:
                groups, inputs = task.epoch_steps(epoch)
                for group, batch in zip(groups, task.step_batches(inputs), strict=True):
                    losses.append(task.step_loss(group, batch)[1])
    finally:
        task.net = original
    return float(torch.cat(losses).mean())


def test_smoke_training_loss_goes_down_and_checkpoint_describes(build, tiny_run):
    out, summary = tiny_run
    records = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    losses = [r["loss"] for r in records if "loss" in r]
    assert len(losses) == TINY.loop.epochs and np.isfinite(losses).all()
    assert all(r["tuples"] == 4 for r in records if "loss" in r)
    task = PointBaselineTask(MINKLOC3D_METHOD, build, TINY, progress=False)
    task.setup(torch.device("cpu"), Distributed(), None)  # the run's initial weights
    state = load_checkpoint(out / "last.pt")
    describer = MINKLOC3D_METHOD.load(state, out / "last.pt")
    epochs = range(1, TINY.loop.epochs + 1)
    before = mean_anchor_loss(task, task.net, epochs)
    after = mean_anchor_loss(task, describer.net, epochs)
    assert after < 0.9 * before, (before, after)
    assert records[0]["epoch"] == 0 and "val_recall_at_1" in records[0]  # the untrained net
    assert summary["best_epoch"] is not None and summary["anchors"] > 0
    assert state["kind"] == MINKLOC3D_KIND and state["epoch"] == TINY.loop.epochs
    cfg = describer.config()
    assert "3 epoch(s)" in cfg["provenance"] and "random init" in cfg["provenance"]
    settings = cfg["settings"]
    assert settings["loss"].startswith("batch-hard triplet, margin 0.2, swap")
    assert "margins" not in settings and settings["quantization_m"] == 0.1
    assert settings["augment"].startswith("[ML1] aug_mode 1")
    manifest = Manifest.read(build)
    val = manifest.split_keyframes("val")
    x, _ = describe_keyframes(describer, manifest, val, 4, False)
    y, _ = describe_keyframes(describer, manifest, val[::-1], 3, False)
    np.testing.assert_allclose(x, y[::-1], atol=1e-5)  # batch / order independent
    np.testing.assert_allclose(np.linalg.norm(x, axis=1), 1, atol=1e-5)


def test_batch_masks_follow_the_ground_truth(build):
    manifest = Manifest.read(build)
    sampler = TupleSampler(manifest.tuples("train"), TINY.training.tuples)
    group = sampler.epoch_tuples(0, 3)
    members = [m for t in group for m in t.members()]
    pos, neg = batch_masks(sampler, members)
    for r, i in enumerate(members):
        for c, j in enumerate(members):
            same_scene = sampler.scene_of[i] == sampler.scene_of[j]
            want_pos = i != j and j in set(sampler.positives[i].tolist())
            want_neg = i != j and (not same_scene or j in set(sampler.negatives[i].tolist()))
            assert (bool(pos[r, c]), bool(neg[r, c])) == (want_pos, want_neg), (i, j)
    start = 0
    for t in group:  # the tuple's own structure holds inside the masks
        size = len(t.members())
        p, n = 1 + len(t.positives), 1 + len(t.positives) + len(t.negatives)
        assert pos[start, start + 1 : start + p].all() and neg[start, start + p : n].all()
        assert neg[start, start + size - 1]  # the other negative
        start += size
    _, with_rescans = batch_masks(sampler, members, rescans_negative=True)
    assert bool((with_rescans >= neg).all())


def test_augmentation_keeps_the_count_removes_by_duplicating_and_is_seeded():
    rng = np.random.default_rng(0)
    xyz = rng.normal(size=(500, 3)).astype(np.float32)
    only_removal = MinkLoc3DAugmentConfig(jitter_sigma=0, translate_max=0, rotate_max_deg=0,
                                          flip_p=0, remove_max=0.5, block_p=1.0)  # fmt: skip
    out = augment_points(xyz, only_removal, np.random.default_rng(1))
    kept = {tuple(p) for p in out}
    assert out.shape == xyz.shape and kept <= {tuple(p) for p in xyz} and len(kept) < 500
    only_rotation = MinkLoc3DAugmentConfig(jitter_sigma=0, translate_max=0, remove_max=0,
                                           block_p=0, flip_p=0, rotate_max_deg=30)  # fmt: skip
    rot = augment_points(xyz, only_rotation, np.random.default_rng(2))
    np.testing.assert_allclose(np.linalg.norm(rot[:, :2], axis=1),
                               np.linalg.norm(xyz[:, :2], axis=1), rtol=1e-5)  # fmt: skip
    np.testing.assert_array_equal(rot[:, 2], xyz[:, 2])
    default = MinkLoc3DAugmentConfig()
    a = augment_points(xyz, default, np.random.default_rng(3))
    np.testing.assert_array_equal(a, augment_points(xyz, default, np.random.default_rng(3)))
    assert np.abs(a - xyz).max() > 0
    with pytest.raises(ValueError):
        MinkLoc3DAugmentConfig(block_p=1.5)


def test_presets_state_the_paper_settings():
    paper, metric = PRESETS["paper"], PRESETS["metric"]
    net, t = paper.model.network, paper.training
    assert (net.planes, net.layers, net.num_top_down, net.conv0_kernel) == ((32, 64, 64),
                                                                           (1, 1, 1), 1, 5)  # fmt: skip
    assert (net.feature_size, net.output_dim, net.gem_p_init, net.num_points) == (256, 256, 3, 4096)
    assert net.quantization_m == 0.01 and net.reads == "points4096"
    assert (paper.model.loss.margin, paper.model.loss.swap) == (0.2, True)
    assert t.optimiser.lr == 1e-5 and t.optimiser.weight_decay == 1e-3 and paper.loop.epochs == 40
    assert t.train_variation and t.queries_per_step == 8
    assert metric.model.network.quantization_m == 0.04 and metric.training.optimiser.lr == 1e-3
    # training loads what the describer reads: the authors' 4,096-point clouds for the paper's
    for name, want in (("paper", "points4096"), ("metric", "points4096"), ("tiny", "clouds")):
        assert MINKLOC3D_METHOD.reads(PRESETS[name].model) == want


def parse(*words: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    cli_point.add_arguments(parser)
    return parser.parse_args(list(words))


def test_cli_resolves_the_method_and_its_settings():
    args = parse("--method", "minkloc3d", "--dataset", "d", "--out", "o", "--preset", "metric",
                 "--set", "model.network.quantization_m=0.02", "--set",
                 "model.loss.margin=0.3")  # fmt: skip
    method, cfg = method_config(args)
    assert method.name == "minkloc3d" and cfg.model.network.quantization_m == 0.02
    assert cfg.model.loss.margin == 0.3
    _, default = method_config(parse("--method", "minkloc3d", "--dataset", "d", "--out", "o"))
    assert default == PRESETS["paper"]
