"""MinkLoc3D on spconv: quantisation, GeM and BasicBlock against plain references, the
architecture's shape, invariances of the descriptor, checkpoints."""

from __future__ import annotations

import dataclasses
import math
import sys

import numpy as np
import pytest
import torch
import torch.nn.functional as F

pytest.importorskip("spconv")

from cgisnet.io.cloud import Cloud
from cgisnet.io.errors import ConfigError, FormatError
from cgisnet.methods.minkloc3d import spconv_cpu
from cgisnet.methods.minkloc3d.describer import (
    MINKLOC3D_KIND,
    MinkLoc3DConfig,
    MinkLoc3DDescriber,
    build_minkloc3d,
    fixed_points,
)
from cgisnet.methods.minkloc3d.network import BasicBlock, gem_pool, quantise_batch
from cgisnet.methods.minkloc3d.presets import MINKLOC3D_METHOD
from cgisnet.methods.point.describer import point_checkpoint_fields
from cgisnet.models.checkpoint import load_checkpoint, save_checkpoint

SMALL = MinkLoc3DConfig(quantization_m=0.25, planes=(4, 8, 8), feature_size=8, output_dim=8,
                        num_points=128, reads="clouds")  # fmt: skip


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def make_cloud(n: int, seed: int, offset=(0.3, -0.2, 2.5)) -> Cloud:
    rng = np.random.default_rng(seed)
    xyz = (rng.normal(size=(n, 3)) + offset).astype(np.float32)
    return Cloud(xyz, rng.integers(0, 256, (n, 3), dtype=np.uint8), np.zeros(n, np.int32))


def trained_like(net: torch.nn.Module, seed: int = 7) -> torch.nn.Module:
    """Non-trivial BatchNorm statistics, so eval mode sees every term."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for mod in net.modules():
            if isinstance(mod, torch.nn.BatchNorm1d):
                c = mod.num_features
                mod.weight.copy_(0.5 + torch.rand(c, generator=g))
                mod.bias.copy_(torch.randn(c, generator=g) * 0.2)
                mod.running_mean.copy_(torch.randn(c, generator=g) * 0.1)
                mod.running_var.copy_(0.5 + torch.rand(c, generator=g))
    return net.eval()


def test_quantisation_matches_a_plain_loop():
    g = torch.Generator().manual_seed(0)
    points = torch.randn(3, 40, 3, generator=g) * 0.3 + torch.tensor([-0.7, 0.1, 2.0])
    q, align = 0.07, 8
    indices, shape = quantise_batch(points, q, align)
    expected, size = [], align
    for b in range(3):
        cells = {tuple(math.floor(float(v) / q) for v in p) for p in points[b].tolist()}
        low = [min(c[a] for c in cells) // align * align for a in range(3)]
        shifted = sorted({(b, *(c[a] - low[a] for a in range(3))) for c in cells})
        expected += shifted
        size = max(size, max(max(s[1:]) for s in shifted) + 1)
    size = -(-size // align) * align
    assert indices.dtype == torch.int32 and indices.is_contiguous()
    assert indices.tolist() == [list(e) for e in expected] and shape == [size] * 3
    assert indices.min() >= 0 and indices[:, 1:].max() < size
    # the shift is a multiple of 8: the stride-2/4/8 cells are those of the absolute grid
    absolute = torch.floor(points.double() / q).long()
    for b in range(3):
        rows = indices[indices[:, 0] == b, 1:].long()
        cells = torch.unique(absolute[b], dim=0)
        assert torch.equal(torch.unique((rows - cells.min(0).values) % 8, dim=0),
                           torch.unique((cells - cells.min(0).values) % 8, dim=0))  # fmt: skip


def test_gem_matches_the_formula():
    g = torch.Generator().manual_seed(1)
    features = torch.randn(11, 5, generator=g, dtype=torch.float64)
    batch = torch.tensor([0, 0, 2, 2, 2, 0, 1, 2, 1, 0, 2])
    p = torch.tensor([2.5], dtype=torch.float64)
    out = gem_pool(features, batch, 3, p)
    for b in range(3):
        rows = [r for r in range(11) if int(batch[r]) == b]
        for c in range(5):
            vals = [max(float(features[r, c]), 1e-6) ** 2.5 for r in rows]
            assert math.isclose(float(out[b, c]), (sum(vals) / len(vals)) ** (1 / 2.5),
                                rel_tol=1e-12)  # fmt: skip


def bn_eval(bn: torch.nn.BatchNorm1d, x: torch.Tensor) -> torch.Tensor:
    return (x - bn.running_mean) / torch.sqrt(bn.running_var + bn.eps) * bn.weight + bn.bias


def test_basic_block_matches_a_dense_submanifold_equivalent():
    sp = spconv_cpu.import_spconv()
    g = torch.Generator().manual_seed(2)
    shape = (5, 5, 5)
    indices = (torch.rand(2, *shape, generator=g) < 0.3).nonzero().to(torch.int32).contiguous()
    feats = torch.randn(len(indices), 3, generator=g, dtype=torch.float64)
    block = trained_like(BasicBlock(sp, 3, 6, "k3")).double()
    out = block(sp.SparseConvTensor(feats, indices, list(shape), 2))
    b, i, j, k = indices.long().T

    def dense_subm(f, w):  # dense conv3d, read back at the active sites only
        grid = torch.zeros(2, *shape, f.shape[1], dtype=f.dtype).index_put((b, i, j, k), f)
        y = F.conv3d(grid.permute(0, 4, 1, 2, 3), w.permute(0, 4, 1, 2, 3), padding=1)
        return y.permute(0, 2, 3, 4, 1)[b, i, j, k]

    with torch.no_grad():
        h = torch.relu(bn_eval(block.bn1, dense_subm(feats, block.conv1.weight)))
        h = bn_eval(block.bn2, dense_subm(h, block.conv2.weight))
        lin, bn = block.shortcut
        expected = torch.relu(h + bn_eval(bn, feats @ lin.weight.T))
    assert torch.equal(out.indices, indices)
    torch.testing.assert_close(out.features, expected, rtol=0, atol=1e-12)


def test_default_architecture_has_the_ml1_size_and_a_stride_4_output():
    net = build_minkloc3d(MinkLoc3DConfig())
    convs = 125 * 32 + (8 * 32 * 32 + 2 * 27 * 32 * 32) + (8 * 32 * 32 + 27 * 32 * 64
            + 27 * 64 * 64 + 32 * 64) + (8 * 64 * 64 + 2 * 27 * 64 * 64)  # fmt: skip
    top_down = 64 * 256 + 8 * 256 * 256 + 64 * 256
    bns = 2 * (32 + 32 + 2 * 32 + 32 + 3 * 64 + 64 + 2 * 64)
    assert sum(p.numel() for p in net.parameters()) == convs + top_down + bns + 1  # + GeM p
    points = torch.from_numpy(np.stack([make_cloud(300, s).xyz for s in (0, 1)]))
    y = trained_like(net).feature_map(points)
    voxels, _ = quantise_batch(points, 0.01)
    stride4 = torch.unique(torch.cat([voxels[:, :1], voxels[:, 1:] // 4], 1), dim=0)
    assert torch.equal(torch.unique(y.indices, dim=0), stride4.to(torch.int32))  # spconv's order
    assert y.features.shape == (len(stride4), 256)


def test_descriptor_is_invariant_to_point_order_and_batching():
    net = trained_like(build_minkloc3d(SMALL, seed=3))
    clouds = [make_cloud(n, s) for n, s in ((90, 0), (128, 1), (400, 2))]
    x = torch.from_numpy(np.stack([fixed_points(SMALL, c, str(k)) for k, c in enumerate(clouds)]))
    with torch.no_grad():
        together = net(x)
        perm = torch.randperm(x.shape[1], generator=torch.Generator().manual_seed(0))
        torch.testing.assert_close(net(x[:, perm]), together, rtol=0, atol=1e-6)
        alone = torch.cat([net(x[i : i + 1]) for i in range(3)])
    torch.testing.assert_close(alone, together, rtol=0, atol=1e-5)
    describer = MinkLoc3DDescriber(net, batch_size=2)
    keys = ["a/1", "a/2", "b/3"]
    d = describer.describe(clouds, keys)
    permuted = []
    for c in clouds:
        p = np.random.default_rng(5).permutation(len(c.xyz))
        permuted.append(Cloud(c.xyz[p], c.rgb[p], c.label[p]))
    np.testing.assert_allclose(describer.describe(permuted[::-1], keys[::-1])[::-1], d, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1, atol=1e-6)
    assert d.shape == (3, 8) and d.dtype == np.float32 and net.training is False


def test_fixed_points_rule():
    cfg = dataclasses.replace(SMALL, num_points=50)
    small, big, exact = make_cloud(20, 0), make_cloud(80, 1), make_cloud(50, 2)
    a = fixed_points(cfg, small, "k")
    assert a.shape == (50, 3) and {tuple(p) for p in a} == {tuple(p) for p in small.xyz}
    b = fixed_points(cfg, big, "k")
    assert len({tuple(p) for p in b}) == 50 and {tuple(p) for p in b} <= {tuple(p) for p in big.xyz}
    np.testing.assert_array_equal(fixed_points(cfg, big, "k"), b)  # keyed: deterministic
    assert not np.array_equal(fixed_points(cfg, big, "other"), b)
    assert not np.array_equal(fixed_points(cfg, big, "k", draw=1), b)
    assert {tuple(p) for p in fixed_points(cfg, exact, "k")} == {tuple(p) for p in exact.xyz}


def test_checkpoint_round_trip_and_damaged_checkpoints(tmp_path):
    net = trained_like(build_minkloc3d(SMALL, seed=4))
    settings = {"epochs": 2}
    path = save_checkpoint(tmp_path / "m.pt", point_checkpoint_fields(MINKLOC3D_KIND, net, net.cfg, "MinkLoc3D (test)", "trained on nothing", settings))  # fmt: skip
    state = load_checkpoint(path)
    assert state["kind"] == MINKLOC3D_KIND
    back = MINKLOC3D_METHOD.load(state, path)
    clouds = [make_cloud(100, 0), make_cloud(200, 1)]
    np.testing.assert_array_equal(back.describe(clouds, ["x/1", "x/2"]),
                                  MinkLoc3DDescriber(net).describe(clouds, ["x/1", "x/2"]))  # fmt: skip
    cfg = back.config()
    assert cfg["provenance"] == "trained on nothing" and cfg["settings"]["epochs"] == 2
    assert cfg["settings"]["quantization_m"] == 0.25 and back.reads == "clouds"
    assert back.name == "MinkLoc3D (test)" and math.isclose(cfg["gem_p"], 3.0)
    damaged = tmp_path / "damaged.pt"
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    damaged.write_bytes(bytes(data))
    with pytest.raises(FormatError):
        load_checkpoint(damaged)
    for field, value in (("kind", "cgisnet.other/1"), ("model_config", {"planes": "wide"}),
                         ("model", {"conv0.weight": torch.zeros(1)})):  # fmt: skip
        with pytest.raises(FormatError, match=field):
            MINKLOC3D_METHOD.load({**state, field: value}, path)
    with pytest.raises(FormatError, match="settings"):
        MINKLOC3D_METHOD.load({k: v for k, v in state.items() if k != "settings"}, path)


def test_load_describer_dispatches_the_kind(tmp_path):
    from cgisnet.methods.registry import load_describer, method_of_kind

    assert method_of_kind(MINKLOC3D_KIND, "m.pt").name == "minkloc3d"
    net = trained_like(build_minkloc3d(SMALL, seed=5))
    path = save_checkpoint(
        tmp_path / "m.pt", point_checkpoint_fields(MINKLOC3D_KIND, net, net.cfg, "M", "p", {})
    )
    describer = load_describer(path, "cpu")
    assert isinstance(describer, MinkLoc3DDescriber) and describer.dim == 8


def test_config_validation_and_missing_spconv(monkeypatch):
    for bad in ({"quantization_m": 0}, {"planes": (4, 8)}, {"num_top_down": 4},
                {"conv0_kernel": 4}, {"output_dim": 7}, {"reads": "images"}):  # fmt: skip
        with pytest.raises(ValueError):
            dataclasses.replace(SMALL, **bad)
    monkeypatch.setitem(sys.modules, "spconv", None)  # as if not installed
    with pytest.raises(ConfigError, match=r"cgisnet\[baselines\]"):
        spconv_cpu.ensure_spconv_cpu_backward()
