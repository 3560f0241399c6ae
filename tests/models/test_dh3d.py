"""Indoor DH3D: the input rule, the network's invariances, the describer, checkpoints, the
training augmentation, and a smoke run of `train-point`'s task whose loss goes down."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from cgisnet.data.inputs import canonicalise, sample_of
from cgisnet.io.cloud import Cloud, read_cloud_ply
from cgisnet.io.config import config_from_dict, config_to_dict
from cgisnet.io.errors import ConfigError, FormatError, InputError
from cgisnet.io.manifest import Manifest
from cgisnet.losses.quadruplet_squared import lazy_quadruplet_squared_loss
from cgisnet.methods.dh3d.describer import IndoorDH3DDescriber, dh3d_points
from cgisnet.methods.dh3d.network import DH3D_KIND, DH3D_NAME, IndoorDH3DConfig, build_indoor_dh3d
from cgisnet.methods.dh3d.presets import (
    INDOOR_DH3D_METHOD,
    PRESETS,
    DH3DAugmentConfig,
    IndoorDH3DTrainConfig,
    augment_points,
    prepare_dh3d,
)
from cgisnet.methods.point.describer import point_checkpoint_fields
from cgisnet.methods.point.task import train_point_baseline
from cgisnet.models.checkpoint import load_checkpoint, save_checkpoint
from cgisnet.retrieval.describe import describe_keyframes
from cgisnet.train.tuple_data import open_training_data

TINY = PRESETS["tiny"].model.network
"""256 points, FPS 32, 16-d features, 4 clusters, 16-d output."""


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def random_cloud(n: int, seed: int) -> Cloud:
    rng = np.random.default_rng(seed)
    xyz = rng.normal(size=(n, 3)).astype(np.float32)
    rgb = rng.integers(0, 256, (n, 3)).astype(np.uint8)
    return Cloud(xyz, rgb, np.zeros(n, np.int32))


def permuted(cloud: Cloud, seed: int) -> Cloud:
    p = np.random.default_rng(seed).permutation(len(cloud.xyz))
    return Cloud(cloud.xyz[p], cloud.rgb[p], cloud.label[p])


def rows(a: np.ndarray) -> list[tuple]:
    return sorted(map(tuple, a.tolist()))


def test_config_is_validated() -> None:
    with pytest.raises(ValueError, match="global_points"):
        IndoorDH3DConfig(num_points=512, global_points=1024, stage2_points=64)
    with pytest.raises(ValueError, match="se_reduction"):
        IndoorDH3DConfig(stage1_dim=30)
    with pytest.raises(ValueError, match="colour_scale"):
        IndoorDH3DConfig(colour_scale=0.0)
    assert IndoorDH3DConfig().in_dim == 6 and IndoorDH3DConfig(use_colour=False).in_dim == 3


def test_a_larger_cloud_keeps_the_points_nearest_its_centroid_shuffled() -> None:
    cloud = random_cloud(400, 0)
    out = dh3d_points(cloud, "scene/1", TINY)
    assert out.shape == (256, 6) and out.dtype == np.float32
    xyz = cloud.xyz.astype(np.float64) - cloud.xyz.astype(np.float64).mean(axis=0)
    nearest = np.argsort((xyz**2).sum(axis=1))[:256]
    expected = np.concatenate([xyz[nearest], cloud.rgb[nearest] / 255.0], axis=1)
    assert np.allclose(rows(out), rows(expected.astype(np.float32)), atol=1e-6)
    again, other_key = dh3d_points(cloud, "scene/1", TINY), dh3d_points(cloud, "scene/2", TINY)
    assert np.array_equal(out, again) and not np.array_equal(out, other_key)
    assert rows(out) == rows(other_key)  # the key draws the shuffle only
    drawn = dh3d_points(cloud, "scene/1", TINY, draw=3)
    assert rows(drawn) == rows(out) and not np.array_equal(drawn, out)


def test_a_smaller_cloud_is_padded_with_duplicates() -> None:
    cloud = random_cloud(100, 1)
    out = dh3d_points(cloud, "k", TINY)
    canonical = canonicalise(sample_of(cloud))
    centred = canonical.xyz.astype(np.float64) - canonical.xyz.astype(np.float64).mean(axis=0)
    original = np.concatenate([centred, canonical.rgb / 255.0], axis=1).astype(np.float32)
    assert out.shape == (256, 6) and np.allclose(out[:100], original, atol=1e-6)
    assert set(map(tuple, out[100:].tolist())) <= set(map(tuple, out[:100].tolist()))
    geometry = dh3d_points(cloud, "k", replace(TINY, use_colour=False))
    assert geometry.shape == (256, 3) and np.array_equal(geometry, out[:, :3])
    with pytest.raises(InputError):
        dh3d_points(random_cloud(0, 0), "empty", TINY)


def test_the_input_ignores_point_order() -> None:
    for n in (100, 400):
        cloud = random_cloud(n, n)
        assert np.array_equal(
            dh3d_points(cloud, "k", TINY), dh3d_points(permuted(cloud, 5), "k", TINY)
        )
        assert np.array_equal(
            dh3d_points(cloud, None, TINY), dh3d_points(permuted(cloud, 6), None, TINY)
        )


def test_network_gives_unit_descriptors_invariant_to_point_order() -> None:
    net = build_indoor_dh3d(TINY, seed=0).eval()
    points = torch.from_numpy(np.stack([dh3d_points(random_cloud(300, s), "k", TINY)
                                        for s in range(3)]))  # fmt: skip
    perm = torch.randperm(256, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        x, y = net(points), net(points[:, perm])
    assert x.shape == (3, 16) and torch.isfinite(x).all()
    np.testing.assert_allclose(x.norm(dim=1).numpy(), 1, atol=1e-6)
    np.testing.assert_allclose(x.numpy(), y.numpy(), atol=1e-5)
    with pytest.raises(ValueError, match="expected points"):
        net(points[:, :100])


def test_describer_is_batch_and_order_independent() -> None:
    net = build_indoor_dh3d(TINY, seed=1)
    net.train()  # the describer switches to eval (running statistics) and back
    clouds = [random_cloud(n, n) for n in (90, 256, 500)]
    keys = ["a/1", "b/2", "c/3"]
    together = IndoorDH3DDescriber(net, batch_size=3).describe(clouds, keys)
    one_by_one = IndoorDH3DDescriber(net, batch_size=1).describe(clouds, keys)
    reversed_ = IndoorDH3DDescriber(net, batch_size=2).describe(clouds[::-1], keys[::-1])
    shuffled = IndoorDH3DDescriber(net, batch_size=3).describe(
        [permuted(c, 9) for c in clouds], keys
    )
    assert net.training and together.shape == (3, 16) and together.dtype == np.float32
    np.testing.assert_allclose(together, one_by_one, atol=1e-5)
    np.testing.assert_allclose(together, reversed_[::-1], atol=1e-5)
    assert np.array_equal(together, shuffled)  # the canonical order: bit-identical
    assert IndoorDH3DDescriber(net).describe([], []).shape == (0, 16)


def test_checkpoint_round_trip_and_faults(tmp_path) -> None:
    net = build_indoor_dh3d(TINY, seed=2)
    path = save_checkpoint(tmp_path / "dh3d.pt", {
        **point_checkpoint_fields(DH3D_KIND, net, net.cfg, DH3D_NAME, "a test", {"epochs": 0}), "epoch": 0})  # fmt: skip
    state = load_checkpoint(path)
    describer = INDOOR_DH3D_METHOD.load(state, path)
    clouds = [random_cloud(200, 3), random_cloud(300, 4)]
    expected = IndoorDH3DDescriber(net).describe(clouds, ["x", "y"])
    assert np.array_equal(describer.describe(clouds, ["x", "y"]), expected)
    from cgisnet.methods.registry import load_describer

    assert np.array_equal(load_describer(path, device="cpu").describe(clouds, ["x", "y"]), expected)
    cfg = describer.config()
    assert state["kind"] == DH3D_KIND and describer.reads == "clouds" and describer.dim == 16
    assert cfg["provenance"] == "a test" and cfg["settings"]["epochs"] == 0
    assert cfg["settings"]["points"] == 256 and cfg["model_config"]["num_points"] == 256
    faults = {
        "kind": {**state, "kind": "cgisnet.pointnetvlad/1"},
        "model_config": {**state, "model_config": {**state["model_config"], "k": 3}},
        "model": {**state, "model": {k: v.reshape(-1)[:1] for k, v in state["model"].items()}},
        "settings": {**state, "settings": [1, 2]},
    }
    for field, bad in faults.items():
        with pytest.raises(FormatError, match=field):
            INDOOR_DH3D_METHOD.load(bad, path)
    data = bytearray(path.read_bytes())
    middle = len(data) // 2
    data[middle : middle + 64] = bytes(64)  # zeroes inside a weight tensor
    broken = tmp_path / "broken.pt"
    broken.write_bytes(bytes(data))
    with pytest.raises(FormatError):
        load_checkpoint(broken)


def test_augmentation_jitters_xyz_within_the_clip_and_rotates_rigidly() -> None:
    points = dh3d_points(random_cloud(300, 7), "k", TINY)
    rng = np.random.default_rng(0)
    jittered = augment_points(points, DH3DAugmentConfig(jitter_sigma=0.05, jitter_clip=0.06), rng)
    delta = jittered[:, :3] - points[:, :3]
    assert np.abs(delta).max() <= 0.06 + 1e-6 and np.abs(delta).max() > 0.05
    assert np.array_equal(jittered[:, 3:], points[:, 3:])
    rotated = augment_points(points, DH3DAugmentConfig(jitter_sigma=0.0, rotation="random_3d"), rng)
    gaps = lambda p: np.linalg.norm(p[:, None, :3] - p[None, :, :3], axis=2)  # noqa: E731
    np.testing.assert_allclose(gaps(rotated), gaps(points), atol=1e-4)
    assert np.abs(rotated[:, :3] - points[:, :3]).max() > 0.1
    model = PRESETS["tiny"].model
    cloud = random_cloud(300, 8)
    assert np.array_equal(prepare_dh3d(model, cloud, "k"), dh3d_points(cloud, "k", TINY))
    assert np.array_equal(prepare_dh3d(model, cloud, "k", 1), prepare_dh3d(model, cloud, "k", 1))
    assert not np.array_equal(
        prepare_dh3d(model, cloud, "k", 1), prepare_dh3d(model, cloud, "k", 2)
    )


def test_paper_preset_states_the_forks_settings() -> None:
    paper = PRESETS["paper"]
    t, net = paper.training, paper.model.network
    assert (t.tuples.num_positives, t.tuples.num_negatives, t.queries_per_step) == (2, 4, 1)
    assert t.loss.positive == "best" and (t.loss.margin, t.loss.second_margin) == (0.5, 0.2)
    assert t.optimiser.lr == 1e-4 and t.train_variation and paper.loop.epochs == 10
    assert (net.num_points, net.neighbours, net.stage2_points, net.global_points) == (
        8192,
        8,
        1024,
        1024,
    )
    assert (net.local_dim, net.global_dim, net.attention_dim, net.num_clusters, net.output_dim) == (
        128, 256, 1024, 64, 256)  # fmt: skip
    assert paper.model.augment == DH3DAugmentConfig(0.01, 0.1, "none")
    assert PRESETS["rotate_3d"].model.augment.rotation == "random_3d"
    # training loads what the describer reads: the builder's 8,192-point clouds for the paper's
    for name, want in (("paper", "points8192"), ("rotate_3d", "points8192"), ("tiny", "clouds")):
        assert INDOOR_DH3D_METHOD.reads(PRESETS[name].model) == want
    assert PRESETS["rotate_3d"].model.network == net
    paper_net = build_indoor_dh3d(replace(TINY, reads="points8192"))
    assert IndoorDH3DDescriber(paper_net).reads == "points8192"
    with pytest.raises(ValueError, match="reads"):
        IndoorDH3DConfig(reads="points4096")
    for name, preset in PRESETS.items():  # what a run records is what `--config` reads back
        assert config_from_dict(IndoorDH3DTrainConfig, config_to_dict(preset), name) == preset
    with pytest.raises(ConfigError, match="rotation"):
        config_from_dict(IndoorDH3DTrainConfig, {"model": {"augment": {"rotation": "z"}}}, "x")


@pytest.fixture(scope="module")
def build(trainable_build):
    """The shared trainable tiny build (tests/conftest.py)."""
    return trainable_build


def fixed_tuple_loss(net, build, cfg) -> float:
    """The training objective (train-mode BatchNorm, no augmentation) on epoch 1's tuples."""
    data = open_training_data(build, cfg.training)
    p, n = cfg.training.tuples.num_positives, cfg.training.tuples.num_negatives
    losses = []
    net.train()
    with torch.no_grad():
        for t in data.sampler.epoch_tuples(1, cfg.training.max_tuples_per_epoch):
            keys = [data.sampler.keys[m] for m in t.members()]
            x = np.stack([prepare_dh3d(cfg.model, read_cloud_ply(data.paths[k]), k) for k in keys])
            d = net(torch.from_numpy(x))[None]
            loss = lazy_quadruplet_squared_loss(d[:, 0], d[:, 1 : 1 + p], d[:, 1 + p : 1 + p + n],
                                                d[:, -1], 0.5, 0.2, "best")  # fmt: skip
            losses.append(float(loss))
    return float(np.mean(losses))


def test_smoke_training_loss_goes_down_and_checkpoint_describes(build, tmp_path) -> None:
    cfg = PRESETS["tiny"]
    summary = train_point_baseline(INDOOR_DH3D_METHOD, build, tmp_path, cfg, "cpu", progress=False)
    records = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in records] == [0, 1, 2, 3] and "val_recall_at_1" in records[0]
    assert all(np.isfinite(r["loss"]) for r in records[1:])
    state = load_checkpoint(tmp_path / "last.pt")
    describer = INDOOR_DH3D_METHOD.load(state, tmp_path / "last.pt")
    untrained = build_indoor_dh3d(TINY, seed=cfg.loop.seed)
    before = fixed_tuple_loss(untrained, build, cfg)
    after = fixed_tuple_loss(describer.net, build, cfg)
    # measured 0.874 → 0.553 (seeded, one thread)
    assert after < 0.8 * before, (before, after)
    config = describer.config()
    assert "3 epoch(s)" in config["provenance"] and "random init" in config["provenance"]
    assert config["settings"]["tuples"] == "2+4+1" and config["settings"]["positive"] == "best"
    assert config["settings"]["jitter"] == "0.01/0.1" and summary["best_epoch"] is not None
    manifest = Manifest.read(build)
    val = manifest.split_keyframes("val")
    x, _ = describe_keyframes(describer, manifest, val, 4, False)
    y, _ = describe_keyframes(describer, manifest, val[::-1], 3, False)
    np.testing.assert_allclose(x, y[::-1], atol=1e-5)
