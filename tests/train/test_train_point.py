"""`train-point` on the tiny synthetic world: PointNetVLAD's smoke runs (on the keyframe clouds and
on the 4,096-point clouds: training loads what the describer reads), presets and the command."""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json

import numpy as np
import pytest
import torch

from cgisnet.cli import train_point as cli_point
from cgisnet.cli.training import method_config
from cgisnet.io.cloud import read_cloud_ply
from cgisnet.io.errors import ConfigError
from cgisnet.io.manifest import Manifest
from cgisnet.io.ply import read_ply
from cgisnet.methods.point.task import PointBaselineTask, train_point_baseline, tuple_losses
from cgisnet.methods.pointnetvlad.network import POINTNETVLAD_KIND, prepare_points
from cgisnet.methods.pointnetvlad.presets import POINTNETVLAD_METHOD, PRESETS
from cgisnet.models.checkpoint import load_checkpoint
from cgisnet.retrieval.describe import describe_keyframes, read_points_ply
from cgisnet.train.runtime import Distributed

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def build(trainable_build):
    """The shared trainable tiny build (tests/conftest.py)."""
    return trainable_build


@pytest.fixture(scope="module")
def tiny_run(build, tmp_path_factory):
    out = tmp_path_factory.mktemp("pnv_run")
    summary = train_point_baseline(POINTNETVLAD_METHOD, build, out, PRESETS["tiny"], "cpu",
                                   progress=False)  # fmt: skip
    return out, summary


def mean_loss(task: PointBaselineTask, net: torch.nn.Module, epochs: range) -> float:
    """The training loss of `net` (in training mode, as a step sees it) on the tuples of the
    given epochs, without changing `net`."""
    net = copy.deepcopy(net).train()
    losses = []
    with torch.no_grad():
        for epoch in epochs:
            groups, inputs = task.epoch_steps(epoch)
            for group, batch in zip(groups, task.step_batches(inputs), strict=True):
                losses.append(tuple_losses(net, batch, len(group), task.cfg.training))
    return float(torch.cat(losses).mean())


def test_smoke_training_loss_goes_down_and_checkpoint_describes(build, tiny_run):
    out, summary = tiny_run
    records = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    losses = [r["loss"] for r in records if "loss" in r]
    assert len(losses) == PRESETS["tiny"].loop.epochs and np.isfinite(losses).all()
    # The loss on the tuples it trained on, untrained net vs trained net: each epoch's record
    # sees other tuples (and a net that changes during the epoch), too noisy a signal here.
    task = PointBaselineTask(POINTNETVLAD_METHOD, build, PRESETS["tiny"], progress=False)
    task.setup(torch.device("cpu"), Distributed(), None)  # the run's initial weights
    trained = POINTNETVLAD_METHOD.load(load_checkpoint(out / "last.pt"), out / "last.pt").net
    epochs = range(1, PRESETS["tiny"].loop.epochs + 1)
    before, after = mean_loss(task, task.net, epochs), mean_loss(task, trained, epochs)
    assert after < 0.9 * before, (before, after)
    assert records[0]["epoch"] == 0 and "val_recall_at_1" in records[0]  # the untrained net
    assert summary["best_epoch"] is not None and summary["anchors"] > 0
    state = load_checkpoint(out / "last.pt")
    assert state["kind"] == POINTNETVLAD_KIND and state["epoch"] == PRESETS["tiny"].loop.epochs
    describer = POINTNETVLAD_METHOD.load(state, out / "last.pt")
    cfg = describer.config()
    assert "3 epoch(s)" in cfg["provenance"] and "random init" in cfg["provenance"]
    assert "keyframe clouds" in cfg["provenance"] and describer.reads == task.reads == "clouds"
    assert cfg["settings"]["tuples"] == "2+4+1" and cfg["settings"]["num_points"] == 256
    manifest = Manifest.read(build)
    val = manifest.split_keyframes("val")
    x, _ = describe_keyframes(describer, manifest, val, 4, False)
    y, _ = describe_keyframes(describer, manifest, val[::-1], 3, False)
    np.testing.assert_allclose(x, y[::-1], atol=1e-5)  # batch / order independent
    np.testing.assert_allclose(np.linalg.norm(x, axis=1), 1, atol=1e-5)
    # The weights moved: the trained net describes differently from the untrained one.
    untrained = POINTNETVLAD_METHOD.build_network(PRESETS["tiny"].model, 0)
    assert any(
        not torch.equal(a, b)
        for a, b in zip(untrained.state_dict().values(), describer.net.state_dict().values(),
                        strict=True)
    )  # fmt: skip


def test_training_reads_the_4096_point_clouds_the_describer_reads(build, tmp_path):
    tiny = PRESETS["tiny"]
    cfg = dataclasses.replace(tiny, name="PointNetVLAD (tiny, 4,096-point clouds)",
                              model=dataclasses.replace(tiny.model, reads="points4096",
                                                        normalise="none"),
                              loop=dataclasses.replace(tiny.loop, epochs=2))  # fmt: skip
    manifest = Manifest.read(build)
    by_id = {kf.id: kf for kf in manifest.keyframes}
    task = PointBaselineTask(POINTNETVLAD_METHOD, build, cfg, progress=False)
    task.setup(torch.device("cpu"), Distributed(), None)
    assert task.reads == "points4096" and task.describer().reads == "points4096"
    assert set(task.data.sampler.keys) <= set(task.paths)
    for key, path in task.paths.items():  # what the task loads: the builder's files, as stored
        assert path == manifest.points_path(by_id[key], "points4096")
        cloud = task.read(path)
        vertex = read_ply(path)["vertex"].data
        assert cloud.xyz.shape == (4096, 3)
        assert all(np.array_equal(cloud.xyz[:, k], vertex[a]) for k, a in enumerate("xyz"))
    # a step stacks the describer's input of those files (not of the keyframe clouds)
    _, inputs = task.epoch_steps(1)
    batch = next(iter(task.step_batches(inputs[:1]))).numpy()
    want = [prepare_points(cfg.model, read_points_ply(task.paths[k]), k, d) for k, d in inputs[0]]
    assert np.array_equal(batch, np.stack(want))
    key = inputs[0][0][0]
    other = prepare_points(cfg.model, read_cloud_ply(manifest.cloud_path(by_id[key])), key)
    assert not np.array_equal(batch[0], other)
    assert batch[0][:, 2].mean() > 0.3  # the camera frame as stored: z is depth, not zero-meaned
    out = tmp_path / "run"
    train_point_baseline(POINTNETVLAD_METHOD, build, out, cfg, "cpu", progress=False)
    describer = POINTNETVLAD_METHOD.load(load_checkpoint(out / "last.pt"), out / "last.pt")
    assert describer.reads == "points4096"
    assert "4,096-point clouds" in describer.config()["provenance"]
    epochs = range(1, cfg.loop.epochs + 1)
    before, after = mean_loss(task, task.net, epochs), mean_loss(task, describer.net, epochs)
    assert after < 0.9 * before, (before, after)


def test_a_method_must_read_what_its_describer_reads(build):
    odd = dataclasses.replace(POINTNETVLAD_METHOD, reads=lambda model: "points8192")
    task = PointBaselineTask(odd, build, PRESETS["tiny"], progress=False)
    with pytest.raises(ConfigError, match="describer reads 'clouds'"):
        task.setup(torch.device("cpu"), Distributed(), None)


def test_presets_state_the_paper_settings():
    paper = PRESETS["paper"]
    t = paper.training
    assert (t.tuples.num_positives, t.tuples.num_negatives, t.queries_per_step) == (2, 18, 2)
    assert t.optimiser.lr == 1e-5 and t.optimiser.lr_decay == 1.0 and paper.loop.epochs == 20
    assert t.loss.positive == "hardest" and (t.loss.margin, t.loss.second_margin) == (0.5, 0.2)
    m = paper.model
    assert (m.num_points, m.feature_dim, m.cluster_size, m.output_dim) == (4096, 1024, 64, 256)
    assert m.feature_transform and m.gating and m.add_batch_norm and not m.use_colour
    assert PRESETS["cgis_tuples"].training.tuples.num_negatives == 6
    assert PRESETS["oxford_norm"].model.normalise == "oxford"
    # the authors' input: their 4,096-point clouds as stored (camera frame, not normalised)
    for name in ("paper", "cgis_tuples", "oxford_norm", "demo"):
        assert PRESETS[name].model.reads == "points4096"
        assert POINTNETVLAD_METHOD.reads(PRESETS[name].model) == "points4096"
    assert m.normalise == "none" and PRESETS["cgis_tuples"].model.normalise == "none"
    assert PRESETS["tiny"].model.reads == "clouds" and PRESETS["tiny"].model.normalise == "camera"


def parse(*words: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    cli_point.add_arguments(parser)
    return parser.parse_args(list(words))


def test_cli_resolves_presets_and_sets(capsys):
    args = parse("--method", "pointnetvlad", "--dataset", "d", "--out", "o", "--preset", "demo",
                 "--set", "training.tuples.num_negatives=5", "--set", "model.normalise=oxford")  # fmt: skip
    method, cfg = method_config(args)
    assert method.name == "pointnetvlad" and cfg.model.num_points == 256
    assert cfg.training.tuples.num_negatives == 5 and cfg.model.normalise == "oxford"
    _, default = method_config(parse("--method", "pointnetvlad", "--dataset", "d", "--out", "o"))
    assert default == PRESETS["paper"]
    with pytest.raises(ConfigError, match="presets"):
        method_config(parse("--method", "pointnetvlad", "--dataset", "d", "--out", "o",
                                "--preset", "nope"))  # fmt: skip
    with pytest.raises(ConfigError, match="normalise"):
        method_config(parse("--method", "pointnetvlad", "--dataset", "d", "--out", "o",
                                "--set", "model.normalise=unit"))  # fmt: skip
    with pytest.raises(SystemExit):
        method_config(parse("--method", "pointnetvlad", "--dataset", "d", "--out", "o",
                                "--help-config"))  # fmt: skip
    assert "training.queries_per_step" in capsys.readouterr().out


def test_cli_run_writes_a_checkpoint_of_the_untrained_net(build, tmp_path):
    out = tmp_path / "run"
    args = parse("--method", "pointnetvlad", "--dataset", str(build), "--out", str(out),
                 "--preset", "tiny", "--set", "loop.epochs=0", "--quiet", "--device", "cpu")  # fmt: skip
    assert cli_point.run(args) == 0
    state = load_checkpoint(out / "best.pt")
    describer = POINTNETVLAD_METHOD.load(state, out / "best.pt")
    assert describer.config()["provenance"].startswith("untrained")
    assert json.loads((out / "summary.json").read_text())["untrained_val_recall_at_1"] is not None
