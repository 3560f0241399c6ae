"""Stage 2 on a tiny synthetic build: frozen encoder, cache = no cache, exact resume, checkpoints."""

from __future__ import annotations

import json
import os
from dataclasses import replace

import numpy as np
import pytest
import torch

from cgisnet.data.batch import Collate
from cgisnet.data.clouds import variant_key
from cgisnet.data.inputs import InputConfig
from cgisnet.io.cloud import read_cloud_ply
from cgisnet.io.errors import ConfigError
from cgisnet.methods.cgisnet.cached_taps import FeatureCache, cached_describer
from cgisnet.methods.cgisnet.describer import PlaceDescriber, load_place_describer
from cgisnet.methods.cgisnet.feature_cache import FP16_DESCRIPTOR_TOLERANCE, build_feature_cache
from cgisnet.methods.cgisnet.place_data import build_network
from cgisnet.methods.cgisnet.place_head import PlaceHeadConfig
from cgisnet.methods.cgisnet.presets import PRESETS, CacheConfig
from cgisnet.methods.cgisnet.stage2 import train_place, tuple_loss
from cgisnet.models import KPFCNN, preset
from cgisnet.models.checkpoint import config_dict, load_checkpoint, save_checkpoint
from cgisnet.retrieval.describe import describe_keyframes
from cgisnet.train.loop import LoopConfig
from cgisnet.train.tuple_data import open_training_data

TINY = replace(
    PRESETS["demo"],
    name="tiny",
    input=InputConfig(max_points=600),
    head=PlaceHeadConfig(num_clusters=8),
    tuples_per_step=2,
    max_tuples_per_epoch=4,
    batch_clouds=4,
    cache=CacheConfig(chunk_keyframes=16),
    loop=LoopConfig(epochs=1),
)
CACHED = replace(TINY, cache=CacheConfig(chunk_keyframes=16, dtype="float32"),
                 loop=LoopConfig(epochs=2), train_variation=False)  # fmt: skip
"""Every load the evaluation input: the cached and the uncached run see the same inputs."""
VARIED = replace(CACHED, train_variation=True,
                 cache=CacheConfig(chunk_keyframes=16, dtype="float32", variants=2))  # fmt: skip
"""Each load one of two cached draws (fresh subset and grid rotation)."""


def with_epochs(cfg, epochs):
    return replace(cfg, loop=replace(cfg.loop, epochs=epochs))


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def build(trainable_build):
    """The shared trainable tiny build (tests/conftest.py)."""
    return trainable_build


@pytest.fixture(scope="module")
def stage1(tmp_path_factory):
    cfg = preset("small", neighbor_limits=(16, 16, 16, 16, 16))
    path = tmp_path_factory.mktemp("stage1") / "best.pt"
    return save_checkpoint(
        path, {"model": KPFCNN(cfg).state_dict(), "kpconv_config": config_dict(cfg)}
    )


@pytest.fixture(scope="module")
def cached_run(build, stage1, tmp_path_factory):
    """Two epochs with a float32 cache: (summary, run folder)."""
    run = tmp_path_factory.mktemp("cached_run")
    return train_place(build, run, CACHED, stage1, device="cpu", progress=False), run


def metrics(run) -> list[dict]:
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


@pytest.mark.slow
def test_encoder_bit_identical_and_same_loss_without_cache(build, stage1, cached_run, tmp_path):
    summary = train_place(
        build,
        tmp_path / "run",
        replace(with_epochs(CACHED, 1), cache=CacheConfig(enabled=False)),
        stage1,
        device="cpu",
        progress=False,
    )
    assert summary["untrained_val_recall_at_1"] is not None and summary["cache"] is None
    before = load_checkpoint(stage1)["model"]
    after = load_checkpoint(tmp_path / "run" / "last.pt")
    encoder = after["encoder"]
    assert encoder and len(encoder) == sum(k.startswith("encoder.") for k in before)
    for name, tensor in encoder.items():  # weights, kernel points and BatchNorm buffers
        assert torch.equal(tensor, before[f"encoder.{name}"]), name
    assert after["epoch"] == 1
    records = metrics(tmp_path / "run")
    assert [r["epoch"] for r in records] == [0, 1] and records[1]["tuples"] == 4
    assert (tmp_path / "run" / "curves.png").is_file()
    # the cached run drew the same tuples from the same head: same untrained recall, same loss
    cached = metrics(cached_run[1])
    assert records[0]["val_recall_at_1"] == cached[0]["val_recall_at_1"]
    assert records[1]["loss"] == pytest.approx(cached[1]["loss"], abs=1e-5)
    untrained = build_network(CACHED, stage1, open_training_data(build, CACHED))[
        0
    ].head.state_dict()
    assert not all(torch.equal(untrained[k], after["head"][k]) for k in untrained)


@pytest.mark.slow
def test_cached_equals_uncached(build, stage1, tmp_path):
    data = open_training_data(build, TINY)
    net, pipeline = build_network(TINY, stage1, data)
    keys = data.cache_keys
    items = [(k, data.paths[k], None) for k in keys]
    keyframes = [kf for kf in data.manifest.keyframes if kf.id in set(keys)]
    keyframes.sort(key=lambda kf: keys.index(kf.id))
    uncached = PlaceDescriber(net, pipeline, "tiny", 4)
    reference, _ = describe_keyframes(uncached, data.manifest, keyframes, 4, progress=False)
    np.testing.assert_allclose(np.linalg.norm(reference, axis=1), 1.0, atol=1e-5)
    tuples = data.sampler.epoch_tuples(0, limit=6)
    members = [[data.sampler.keys[i] for i in t.members()] for t in tuples]
    row = {k: i for i, k in enumerate(keys)}
    rows = torch.tensor([[row[k] for k in m] for m in members])
    loss_ref = tuple_loss(torch.from_numpy(reference), rows, TINY)
    levels = TINY.head.levels
    for dtype, tol in (("float32", 2e-5), ("float16", FP16_DESCRIPTOR_TOLERANCE)):
        folder = build_feature_cache(
            tmp_path, net, pipeline, items, levels, data.manifest.dataset_id, dtype, 16, 4,
            progress=False,
        )  # fmt: skip
        cache = FeatureCache(folder, net.kpconv_cfg.num_levels)
        assert len(cache) == len(keys)
        cached = cached_describer(net, cache, "tiny")
        got, _ = describe_keyframes(cached, data.manifest, keyframes, 8, progress=False)
        err = float(np.abs(got - reference).max())
        assert err <= tol, (dtype, err)
        loss = tuple_loss(torch.from_numpy(got), rows, TINY)
        torch.testing.assert_close(loss, loss_ref, atol=4 * tol, rtol=0)
        print(
            f"{dtype}: max |Δ descriptor| = {err:.2e}, {cache.disk_bytes() / len(cache) / 1024:.1f} KiB/keyframe"
        )


@pytest.mark.slow
@pytest.mark.slow
def test_cached_training_draws_equal_the_encoder_on_the_same_draw(build, stage1, tmp_path):
    """The cache's training variants are the encoder's taps of exactly those draws (a fresh point
    subset and grid rotation each), and two draws of one keyframe really differ."""
    data = open_training_data(build, TINY)
    net, pipeline = build_network(TINY, stage1, data)
    keys = data.sampler.keys[:4]
    items = [(k, data.paths[k], d) for d in (0, 1) for k in keys]
    folder = build_feature_cache(
        tmp_path, net, pipeline, items, TINY.head.levels, data.manifest.dataset_id, "float32",
        16, 4, progress=False,
    )  # fmt: skip
    cache = FeatureCache(folder, net.kpconv_cfg.num_levels)
    cached = cached_describer(net, cache, "tiny")
    collate = Collate(net.kpconv_cfg.pyramid(random_grid_rotation=True))
    for d in (0, 1):
        names = [variant_key(k, d) for k in keys]
        got = cached.describe([None] * len(keys), names)
        inputs = [pipeline.place_input(read_cloud_ply(data.paths[k]), k, d) for k in keys]
        with torch.no_grad():
            want = net.eval()(collate(inputs)).numpy()
        np.testing.assert_allclose(got, want, atol=2e-5)
    zero = cached.describe([None] * len(keys), [variant_key(k, 0) for k in keys])
    one = cached.describe([None] * len(keys), [variant_key(k, 1) for k in keys])
    assert np.abs(zero - one).max() > 1e-4  # the draws differ (far beyond float noise) ...
    taps0, _ = cache.taps([variant_key(k, 0) for k in keys])
    taps1, _ = cache.taps([variant_key(k, 1) for k in keys])
    assert taps0[2].shape != taps1[2].shape or not torch.equal(taps0[2], taps1[2])  # ... inputs too


def test_cache_fingerprint_and_chunk_resume(build, stage1, tmp_path):
    data = open_training_data(build, TINY)
    net, pipeline = build_network(TINY, stage1, data)
    items = [(k, data.paths[k], None) for k in data.cache_keys]
    dataset_id = data.manifest.dataset_id

    def fill(net, pipeline, items, dataset_id=dataset_id):
        return build_feature_cache(
            tmp_path, net, pipeline, items, (2, 3, 4), dataset_id, "float16", 16, 4, progress=False
        )

    folder = fill(net, pipeline, items)
    chunk0, chunk1 = folder / "chunk_00000_level3.npy", folder / "chunk_00001.json"
    stamp = chunk0.stat().st_mtime_ns
    os.remove(chunk1)
    (folder / "index.json").unlink()
    with pytest.raises(FileNotFoundError):
        FeatureCache(folder, 5)
    assert fill(net, pipeline, items) == folder
    assert chunk0.stat().st_mtime_ns == stamp and chunk1.is_file()  # only the lost chunk redone
    levels, lengths = FeatureCache(folder, 5).taps(data.cache_keys[:3])
    assert levels[0] is None and levels[2].shape[1] == net.encoder.level_dims[2]
    assert int(lengths[4].sum()) == levels[4].shape[0]
    # another encoder, transform or dataset gets another folder: a stale cache is never read
    other_net, other = build_network(replace(TINY, input=InputConfig(max_points=500)), stage1, data)
    with torch.no_grad():
        next(iter(net.encoder.parameters())).add_(1.0)
    names = {
        folder.name,
        fill(net, pipeline, items[:2]).name,
        fill(other_net, other, items[:2]).name,
        fill(other_net, other, items[:2], "another").name,
    }
    assert len(names) == 4


@pytest.mark.slow
def test_exact_resume_and_standalone_checkpoint(build, stage1, tmp_path):
    full_dir = tmp_path / "full"
    full = train_place(build, full_dir, VARIED, stage1, device="cpu", progress=False)
    train_place(build, tmp_path / "part", with_epochs(VARIED, 1), stage1, device="cpu",
                progress=False)  # fmt: skip
    resumed = train_place(build, tmp_path / "part", VARIED, stage1, device="cpu", progress=False)
    a = load_checkpoint(full_dir / "last.pt")
    b = load_checkpoint(tmp_path / "part" / "last.pt")
    for k in a["head"]:
        assert torch.equal(a["head"][k], b["head"][k]), k
    assert a["optimizer"]["state"][0]["step"] == b["optimizer"]["state"][0]["step"]
    assert full["best_val_recall_at_1"] == resumed["best_val_recall_at_1"]
    assert [r["loss"] for r in metrics(full_dir)[1:]] == [
        r["loss"] for r in metrics(tmp_path / "part")[1:]
    ]
    assert [r["epoch"] for r in metrics(tmp_path / "part")] == [0, 1, 2]
    other = replace(VARIED, optimiser=replace(VARIED.optimiser, lr=0.5))
    with pytest.raises(ConfigError, match=r"optimiser\.lr"):
        train_place(build, tmp_path / "part", other, stage1, device="cpu", progress=False)
    # best.pt rebuilds the network alone (no stage-1 file needed)
    best = load_checkpoint(full_dir / "best.pt")
    describer = load_place_describer(full_dir / "best.pt", device="cpu")
    assert describer.name == "tiny" and describer.dim == 256
    assert best["epoch"] == full["best_epoch"] == best["best"]["epoch"]
    assert best["kpconv_config"]["neighbor_limits"] == [16] * 5


@pytest.mark.slow
def test_no_semantics_trains_the_encoder(build, tmp_path):
    cfg = replace(
        PRESETS["demo_no_semantics"],
        input=InputConfig(max_points=400),
        head=PlaceHeadConfig(num_clusters=8),
        max_tuples_per_epoch=2,
        tuples_per_step=2,
        batch_clouds=4,
        loop=LoopConfig(epochs=1),
    )
    train_place(build, tmp_path / "ns", cfg, None, device="cpu", progress=False)
    state = load_checkpoint(tmp_path / "ns" / "last.pt")
    fresh = KPFCNN(preset("small")).encoder.state_dict()
    changed = [
        k
        for k, v in state["encoder"].items()
        if "kernel_points" not in k and not torch.equal(v, fresh[k])
    ]
    assert changed and state["train_encoder"]
    assert state["kpconv_config"]["neighbor_limits"] is not None  # calibrated
    assert load_place_describer(tmp_path / "ns" / "last.pt", device="cpu").net.train_encoder
    with pytest.raises(ConfigError, match="from scratch"):
        train_place(build, tmp_path / "ns2", cfg, "stage1.pt", device="cpu", progress=False)
    with pytest.raises(ConfigError, match="stage-1 checkpoint"):
        train_place(build, tmp_path / "ns3", TINY, None, device="cpu", progress=False)


def test_presets_and_cli_help(capsys):
    assert set(PRESETS) >= {
        "default",
        "no_colour",
        "no_geometry",
        "no_semantics",
        "fixed_density",
        "demo",
    }
    assert PRESETS["no_geometry"].head.levels == (2, 3, 4)
    fixed = PRESETS["fixed_density"]
    assert fixed.input.max_points == 4096 and not fixed.input.use_colour
    assert not PRESETS["no_semantics"].cache.enabled and PRESETS["no_semantics"].encoder.train
    d = PRESETS["default"]
    opt = d.optimiser
    assert (opt.lr, opt.weight_decay, opt.lr_decay, d.head.num_clusters, d.loop.epochs) == (
        1e-4, 1e-3, 0.9, 64, 60,
    )  # fmt: skip
    from cgisnet.cli import main

    with pytest.raises(SystemExit):
        main(["train-place", "--help"])
    assert "--stage1" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["train-place", "--dataset", "d", "--out", "o", "--help-config"])
    listing = capsys.readouterr().out
    assert "optimiser.lr (float, default 0.0001)" in listing and "Adam learning rate" in listing


@pytest.mark.slow
def test_ddp_two_cpu_ranks_share_the_epoch(build, stage1, tmp_path):
    """`torchrun` with 2 gloo ranks: every rank's tuples are counted in the epoch record."""
    import subprocess
    import sys

    run = tmp_path / "ddp"
    cmd = [
        sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
        "-m", "cgisnet", "train-place", "--dataset", str(build),
        "--out", str(run), "--preset", "demo", "--stage1", str(stage1), "--set", "loop.epochs=1",
        "--set", "max_tuples_per_epoch=16", "--device", "cpu", "--quiet",
    ]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    cfg = PRESETS["demo"]
    tuples = open_training_data(build, cfg).sampler.epoch_tuples(1, 16)
    steps = [
        tuples[i : i + cfg.tuples_per_step] for i in range(0, len(tuples), cfg.tuples_per_step)
    ]
    steps = steps[: len(steps) // 2 * 2]
    record = metrics(run)[1]
    assert record["steps"] == len(steps) >= 2
    assert record["tuples"] == sum(len(s) for s in steps)
    assert np.isfinite(record["loss"]) and record["loss"] >= 0
