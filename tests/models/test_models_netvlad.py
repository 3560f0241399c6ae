"""NetVLAD and the place head against their formulas written as loops; invariances."""

from __future__ import annotations

import math

import pytest
import torch

from cgisnet.models.netvlad import NetVLAD
from cgisnet.models.place_head import PlaceHead, PlaceHeadConfig


def vlad_by_loops(net: NetVLAD, x: torch.Tensor) -> torch.Tensor:
    """SPEC C.3 literally, one cloud, with Python loops over clusters and dimensions."""
    w, b = net.assignment.weight, net.assignment.bias
    n, d = x.shape
    k = net.num_clusters
    flat = []
    v = torch.zeros(d, k, dtype=torch.float64)
    for i in range(n):
        logits = [float(x[i] @ w[c] + b[c]) for c in range(k)]
        m = max(logits)
        e = [math.exp(z - m) for z in logits]
        a = [z / sum(e) for z in e]
        for c in range(k):
            v[:, c] += a[c] * (x[i].double() - net.centres[:, c].double())
    for c in range(k):
        v[:, c] /= v[:, c].norm()
    for dd in range(d):
        for c in range(k):
            flat.append(v[dd, c])
    flat = torch.stack(flat)
    flat = flat / flat.norm()
    out = net.reduction.weight.double() @ flat + net.reduction.bias.double()
    return out / out.norm()


@torch.no_grad()
def test_netvlad_matches_loops():
    torch.manual_seed(0)
    net = NetVLAD(feature_dim=6, num_clusters=4, out_dim=5)
    x = torch.randn(9, 6)
    got = net(x, torch.tensor([9]))[0].double()
    torch.testing.assert_close(got, vlad_by_loops(net, x), atol=1e-5, rtol=1e-5)


@torch.no_grad()
def test_netvlad_unit_norm_order_and_batch_independent():
    torch.manual_seed(1)
    net = NetVLAD(feature_dim=8, num_clusters=3, out_dim=4)
    a, b = torch.randn(7, 8), torch.randn(12, 8)
    both = net(torch.cat([a, b]), torch.tensor([7, 12]))
    torch.testing.assert_close(both.norm(dim=1), torch.ones(2))
    torch.testing.assert_close(both[0], net(a, torch.tensor([7]))[0], atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(both[1], net(b, torch.tensor([12]))[0], atol=1e-6, rtol=1e-5)
    perm = torch.randperm(12)
    torch.testing.assert_close(net(b[perm], torch.tensor([12]))[0], both[1], atol=1e-6, rtol=1e-5)


def test_netvlad_rejects_bad_lengths():
    net = NetVLAD(feature_dim=4, num_clusters=2, out_dim=3)
    with pytest.raises(ValueError, match="lengths sum"):
        net(torch.randn(5, 4), torch.tensor([3]))
    with pytest.raises(ValueError, match="at least one point"):
        net(torch.randn(3, 4), torch.tensor([3, 0]))


def make_taps(lengths_per_level, dims, seed=0):
    g = torch.Generator().manual_seed(seed)
    feats = [
        torch.randn(sum(ls), d, generator=g) for ls, d in zip(lengths_per_level, dims, strict=True)
    ]
    return feats, [torch.tensor(ls) for ls in lengths_per_level]


@torch.no_grad()
def test_place_head_batch_equals_each_alone_and_unit_norm():
    torch.manual_seed(2)
    cfg = PlaceHeadConfig(level_dims=(4, 6, 8), levels=(0, 1, 2), num_clusters=3, out_dim=5)
    head = PlaceHead(cfg)
    lengths = [[10, 7], [5, 3], [2, 1]]
    feats, lens = make_taps(lengths, cfg.level_dims)
    both = head(feats, lens)
    torch.testing.assert_close(both.norm(dim=1), torch.ones(2))
    for cloud in range(2):
        alone_feats, alone_lens = [], []
        for lvl in range(3):
            start = sum(lengths[lvl][:cloud])
            alone_feats.append(feats[lvl][start : start + lengths[lvl][cloud]])
            alone_lens.append(torch.tensor([lengths[lvl][cloud]]))
        alone = head(alone_feats, alone_lens)[0]
        torch.testing.assert_close(alone, both[cloud], atol=1e-6, rtol=1e-5)


def test_place_head_widest_level_is_not_projected_and_levels_select():
    cfg = PlaceHeadConfig(level_dims=(4, 6, 8), levels=(1, 2), num_clusters=2, out_dim=3)
    head = PlaceHead(cfg)
    assert isinstance(head.projections["2"], torch.nn.Identity)
    assert head.projections["1"].linear.in_features == 6
    assert "0" not in head.projections
    feats, lens = make_taps([[3], [4], [2]], cfg.level_dims)
    out = head(feats, lens)
    out.sum().backward()
    for name, p in head.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
