"""PointNetVLAD: layers against per-point loops, input rule, invariances, checkpoints."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from cgisnet.io.cloud import Cloud
from cgisnet.io.errors import FormatError, InputError
from cgisnet.methods.point.describer import point_checkpoint_fields
from cgisnet.methods.pointnetvlad.network import (
    POINTNETVLAD_KIND,
    STN,
    PointNetVLADConfig,
    PointNetVLADDescriber,
    build_pointnetvlad,
    max_over_points,
    prepare_points,
)
from cgisnet.methods.pointnetvlad.presets import POINTNETVLAD_METHOD
from cgisnet.models.checkpoint import load_checkpoint, save_checkpoint

SMALL = PointNetVLADConfig(num_points=32, feature_dim=16, cluster_size=4, output_dim=8)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def make_cloud(n: int, seed: int, centroid=(0.1, -0.2, 2.5)) -> Cloud:
    rng = np.random.default_rng(seed)
    xyz = rng.normal(size=(n, 3)).astype(np.float32)
    rgb = rng.integers(0, 256, size=(n, 3), dtype=np.uint8)
    return Cloud(xyz, rgb, np.zeros(n, np.int32), np.array(centroid, np.float64))


def permuted(cloud: Cloud, seed: int) -> Cloud:
    p = np.random.default_rng(seed).permutation(len(cloud.xyz))
    return Cloud(cloud.xyz[p], cloud.rgb[p], cloud.label[p], cloud.centroid_camera)


def trained_like(net: torch.nn.Module, seed: int = 7) -> torch.nn.Module:
    """Non-trivial BatchNorm statistics and a non-identity STN output, so eval mode sees every
    term (a fresh net has running mean 0 / var 1 and zero-initialised STN heads)."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for mod in net.modules():
            if isinstance(mod, torch.nn.BatchNorm1d):
                c = mod.num_features
                mod.weight.copy_(0.5 + torch.rand(c, generator=g))
                mod.bias.copy_(torch.randn(c, generator=g) * 0.2)
                mod.running_mean.copy_(torch.randn(c, generator=g) * 0.1)
                mod.running_var.copy_(0.5 + torch.rand(c, generator=g))
            if isinstance(mod, STN):
                mod.fc_out.weight.copy_(torch.randn(mod.fc_out.weight.shape, generator=g) * 0.01)
    return net.eval()


def linear_by_loop(layer: torch.nn.Linear, v: torch.Tensor) -> torch.Tensor:
    """W v + b for one vector, one output at a time."""
    w, b = layer.weight.double(), layer.bias.double()
    return torch.stack([w[o] @ v + b[o] for o in range(w.shape[0])])


def stn_by_loops(stn: STN, x: torch.Tensor) -> torch.Tensor:
    """docs/paper.md K3.2 STN3d for one cloud (N, C): per point MLP, max over points, FCs."""
    per_point = []
    for i in range(x.shape[0]):
        h = x[i].double()
        for layer in stn.point_layers:
            h = torch.clamp(linear_by_loop(layer, h), min=0)
        per_point.append(h)
    g = per_point[0]
    for h in per_point[1:]:
        g = torch.maximum(g, h)
    for layer in stn.fc_layers:
        g = torch.clamp(linear_by_loop(layer, g), min=0)
    t = linear_by_loop(stn.fc_out, g).reshape(stn.k, stn.k)
    return t + torch.eye(stn.k, dtype=torch.float64)


def bn_eval(bn: torch.nn.BatchNorm1d, v: torch.Tensor) -> torch.Tensor:
    mean, var = bn.running_mean.double(), bn.running_var.double()
    return (v - mean) / torch.sqrt(var + bn.eps) * bn.weight.double() + bn.bias.double()


@torch.no_grad()
def test_stn_starts_as_identity_and_matches_loops():
    torch.manual_seed(0)
    stn = STN(3, 3)
    x = torch.randn(2, 9, 3)
    torch.testing.assert_close(stn(x), torch.eye(3).expand(2, 3, 3))
    torch.nn.init.normal_(stn.fc_out.weight, std=0.01)
    torch.nn.init.normal_(stn.fc_out.bias, std=0.1)
    got = stn(x)
    for b in range(2):
        torch.testing.assert_close(got[b].double(), stn_by_loops(stn, x[b]), atol=1e-5, rtol=1e-4)


@torch.no_grad()
def test_trunk_matches_per_point_loops_in_eval_mode():
    torch.manual_seed(1)
    net = trained_like(build_pointnetvlad(SMALL, seed=1))
    trunk = net.trunk
    x = torch.randn(1, 6, 3)
    got = trunk(x)[0].double()
    t3, t64 = stn_by_loops(trunk.stn, x[0]), None
    rows = [x[0, i].double() @ t3 for i in range(6)]
    for j, (layer, bn) in enumerate(zip(trunk.layers, trunk.bns, strict=True)):
        rows = [bn_eval(bn, linear_by_loop(layer, r)) for r in rows]
        if j != len(trunk.layers) - 1:  # conv5: BN, no ReLU
            rows = [torch.clamp(r, min=0) for r in rows]
        if j == 1:
            t64 = stn_by_loops(trunk.feature_stn, torch.stack(rows).float())
            rows = [r @ t64 for r in rows]
    torch.testing.assert_close(got, torch.stack(rows), atol=1e-4, rtol=1e-4)


def test_prepare_points_rule():
    big, small, exact = make_cloud(100, 0), make_cloud(10, 1), make_cloud(32, 2)
    a = prepare_points(SMALL, big, "s/1")
    assert a.shape == (32, 3) and a.dtype == np.float32
    rows = {tuple(r) for r in big.xyz.tolist()}
    assert len({tuple(r) for r in a.tolist()}) == 32 and all(tuple(r) in rows for r in a.tolist())
    np.testing.assert_array_equal(a, prepare_points(SMALL, permuted(big, 3), "s/1"))
    assert not np.array_equal(a, prepare_points(SMALL, big, "s/2"))  # seeded by the key
    assert not np.array_equal(a, prepare_points(SMALL, big, "s/1", draw=1))  # a training draw
    b = prepare_points(SMALL, small, "s/1")
    assert {tuple(r) for r in b.tolist()} == {tuple(r) for r in small.xyz.tolist()}
    assert sorted(map(tuple, exact.xyz.tolist())) == sorted(
        map(tuple, prepare_points(SMALL, exact, "k").tolist())
    )
    ox = prepare_points(dataclasses.replace(SMALL, normalise="oxford"), big, "s/1")
    np.testing.assert_allclose(ox.mean(axis=0), 0, atol=1e-6)
    assert np.isclose(np.abs(ox).max(), 1.0)
    cam = prepare_points(dataclasses.replace(SMALL, normalise="camera"), big, "s/1")
    np.testing.assert_allclose(cam, a + big.centroid_camera.astype(np.float32), atol=1e-6)
    col = prepare_points(dataclasses.replace(SMALL, use_colour=True), big, "s/1")
    assert col.shape == (32, 6) and 0 <= col[:, 3:].min() and col[:, 3:].max() <= 1
    np.testing.assert_array_equal(col[:, :3], a)
    with pytest.raises(InputError, match="centroid"):
        no_centroid = dataclasses.replace(big, centroid_camera=None)
        prepare_points(dataclasses.replace(SMALL, normalise="camera"), no_centroid, "s/1")


@torch.no_grad()
def test_descriptor_is_invariant_to_point_order_and_batching():
    net = trained_like(build_pointnetvlad(SMALL, seed=2))
    x = torch.from_numpy(prepare_points(SMALL, make_cloud(32, 4), "k"))[None]
    perm = torch.randperm(32, generator=torch.Generator().manual_seed(5))
    torch.testing.assert_close(net(x[:, perm]), net(x), atol=1e-5, rtol=1e-5)
    describer = PointNetVLADDescriber(net, batch_size=2)
    clouds = [make_cloud(32, 6), make_cloud(80, 7), make_cloud(12, 8)]
    keys = ["a/1", "a/2", "b/1"]
    all_at_once = describer.describe(clouds, keys)
    assert all_at_once.shape == (3, 8) and all_at_once.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(all_at_once, axis=1), 1, atol=1e-6)
    for i in range(3):
        alone = describer.describe([permuted(clouds[i], 9)], [keys[i]])[0]
        np.testing.assert_allclose(alone, all_at_once[i], atol=1e-5)
    assert not net.training or pytest.fail("describe must restore the mode")


def test_checkpoint_round_trip_and_config(tmp_path):
    net = trained_like(build_pointnetvlad(SMALL, seed=3))
    fields = point_checkpoint_fields(
        POINTNETVLAD_KIND, net, net.cfg, "PNV test", "trained on nothing", {"lr": 1e-5}
    )
    assert fields["kind"] == POINTNETVLAD_KIND
    path = save_checkpoint(tmp_path / "pnv.pt", fields)
    loaded = POINTNETVLAD_METHOD.load(load_checkpoint(path), path)
    clouds, keys = [make_cloud(50, 10), make_cloud(20, 11)], ["x/1", "x/2"]
    np.testing.assert_array_equal(
        loaded.describe(clouds, keys), PointNetVLADDescriber(net).describe(clouds, keys)
    )
    # `--method RUN/best.pt` finds it by its kind
    from cgisnet.methods.registry import load_describer

    by_method = load_describer(path, device="cpu")
    np.testing.assert_array_equal(by_method.describe(clouds, keys), loaded.describe(clouds, keys))
    cfg = loaded.config()
    assert loaded.name == "PNV test" and loaded.dim == 8 and loaded.reads == "clouds"
    assert cfg["provenance"] == "trained on nothing"
    assert cfg["settings"]["lr"] == 1e-5 and cfg["settings"]["num_points"] == 32


def test_broken_checkpoints_are_format_errors(tmp_path):
    net = build_pointnetvlad(SMALL, seed=4)
    good = point_checkpoint_fields(POINTNETVLAD_KIND, net, net.cfg, "PNV", "p", {})
    path = save_checkpoint(tmp_path / "good.pt", good)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF  # a flipped byte inside the weights
    (tmp_path / "flipped.pt").write_bytes(bytes(data))
    with pytest.raises(FormatError):
        load_checkpoint(tmp_path / "flipped.pt")
    state = load_checkpoint(path)
    cases = {
        "kind": {**state, "kind": "cgisnet.place/1"},
        "model_config": {**state, "model_config": {**state["model_config"], "normalise": "x"}},
        "model": {**state, "model": {k: v for k, v in state["model"].items() if "fc_out" not in k}},
        "provenance": {k: v for k, v in state.items() if k != "provenance"},
    }
    other = build_pointnetvlad(dataclasses.replace(SMALL, output_dim=4)).state_dict()
    cases["model "] = {**state, "model": other}  # weights of another shape
    for field, broken in cases.items():
        with pytest.raises(FormatError, match=field.strip()):
            POINTNETVLAD_METHOD.load(broken, tmp_path / "broken.pt")


def test_config_is_validated():
    for bad in (dict(num_points=0), dict(cluster_size=0), dict(normalise="unit"),
                dict(reads="images")):  # fmt: skip
        with pytest.raises(ValueError):
            PointNetVLADConfig(**bad)
    # "camera" adds back a keyframe cloud's centroid: the other inputs have none to add
    for reads in ("points4096", "points8192"):
        with pytest.raises(ValueError, match="camera"):
            PointNetVLADConfig(reads=reads, normalise="camera")
        assert PointNetVLADConfig(reads=reads, normalise="oxford").reads == reads


def test_the_describer_reads_what_its_config_says():
    for reads in ("clouds", "points4096", "points8192"):
        cfg = dataclasses.replace(SMALL, reads=reads, normalise="none")
        describer = PointNetVLADDescriber(build_pointnetvlad(cfg))
        assert describer.reads == reads and describer.config()["settings"]["reads"] == reads


def test_max_over_points_matches_torch_max_values_and_gradient():
    x = torch.randn(2, 7, 5, requires_grad=True)
    w = torch.randn(2, 5)
    (max_over_points(x) * w).sum().backward()
    got = x.grad.clone()
    x.grad = None
    (x.max(dim=1).values * w).sum().backward()
    torch.testing.assert_close(got, x.grad)
    torch.testing.assert_close(max_over_points(x), x.max(dim=1).values)
