"""NetVLAD and the place head against their formulas written as loops; invariances."""

from __future__ import annotations

import math

import pytest
import torch

from cgisnet.methods.cgisnet.place_head import PlaceHead, PlaceHeadConfig
from cgisnet.models.netvlad import NetVLAD


def vlad_by_loops(net: NetVLAD, x: torch.Tensor) -> torch.Tensor:
    """docs/paper.md C.3 literally, one cloud, with Python loops over clusters and dimensions."""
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


@torch.no_grad()
def test_netvlad_kmeans_init_assigns_each_point_to_its_nearest_centre():
    """After `init_from_features` the soft assignment is softmax(−α‖x − c_k‖²): its argmax is the
    nearest centre, the centres sit on the data's clusters, and the second-nearest centre gets
    `tail` of the nearest one's weight on average (geometric mean)."""
    gen = torch.Generator().manual_seed(0)
    k, d = 8, 6
    true_centres = 10 * torch.randn(k, d, generator=gen)
    x = (true_centres[:, None, :] + 0.3 * torch.randn(k, 40, d, generator=gen)).reshape(-1, d)
    net = NetVLAD(d, k, 4)
    alpha = net.init_from_features(x, seed=0, tail=0.01)
    centres = net.centres.T  # (K, D)
    nearest = torch.cdist(x, centres).argmin(dim=1)
    logits = x @ net.assignment.weight.T + net.assignment.bias
    assert torch.equal(logits.argmax(dim=1), nearest)
    # k-means converged: every centre is the mean of the points nearest to it
    for c in nearest.unique():
        assert torch.allclose(centres[c], x[nearest == c].mean(dim=0), atol=1e-3)
    top2 = torch.softmax(logits.double(), dim=1).topk(2, dim=1).values
    assert math.isclose(float(torch.log(top2[:, 1] / top2[:, 0]).mean().exp()), 0.01, rel_tol=1e-3)
    assert alpha > 0


def test_netvlad_kmeans_init_refuses_too_few_features():
    net = NetVLAD(6, 8, 4)
    with pytest.raises(ValueError, match="at least 8 features of size 6"):
        net.init_from_features(torch.randn(5, 6))


@torch.no_grad()
def test_place_head_cluster_init_is_seeded_and_needs_every_level():
    cfg = PlaceHeadConfig(levels=(0, 2), level_dims=(4, 6, 8), num_clusters=4, out_dim=3)
    taps = [torch.randn(50, 4), None, torch.randn(30, 8)]
    heads = [PlaceHead(cfg) for _ in range(3)]
    heads[1].load_state_dict(heads[0].state_dict())
    before = heads[0].netvlad.centres.clone()
    heads[0].init_clusters(taps, rows=20, seed=1)
    heads[1].init_clusters(taps, rows=20, seed=1)
    assert torch.equal(heads[0].netvlad.centres, heads[1].netvlad.centres)
    assert not torch.equal(heads[0].netvlad.centres, before)
    with pytest.raises(ValueError, match="no features of level 2"):
        heads[2].init_clusters([taps[0], None, None], rows=20, seed=1)
