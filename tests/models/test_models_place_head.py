"""The fused place head against the plain algorithm: concatenate each cloud's levels, then VLAD."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from cgisnet.methods.cgisnet.place_head import PlaceHead, PlaceHeadConfig
from cgisnet.models import netvlad as netvlad_module
from cgisnet.models.netvlad import NetVLAD

PAPER_DIMS = (64, 128, 256, 512, 1024)


def reference_head(head: PlaceHead, feats, lens) -> torch.Tensor:
    """The obvious algorithm: project each level, one concatenated set per cloud, VLAD per cloud."""
    net = head.netvlad
    parts = [
        torch.split(head.projections[str(lvl)](feats[lvl]), lens[lvl].tolist())
        for lvl in head.cfg.levels
    ]
    vlads = []
    for per_level in zip(*parts, strict=True):
        x = torch.cat(per_level)
        a = torch.softmax(x @ net.assignment.weight.T + net.assignment.bias, dim=1)
        v = x.T @ a - net.centres * a.sum(dim=0, keepdim=True)
        vlads.append(F.normalize(F.normalize(v, dim=0).reshape(-1), dim=0))
    return F.normalize(net.reduction(torch.stack(vlads)), dim=1)


def make_taps(lengths_per_level, dims, seed=0, dtype=torch.float32):
    g = torch.Generator().manual_seed(seed)
    feats = [
        torch.randn(sum(ls), d, generator=g, dtype=dtype)
        for ls, d in zip(lengths_per_level, dims, strict=True)
    ]
    return feats, [torch.tensor(ls) for ls in lengths_per_level]


def loss_and_grads(head, fn, feats, lens, weights):
    head.zero_grad(set_to_none=True)
    out = fn(head, feats, lens)
    (out * weights).sum().backward()
    grads = {n: p.grad.clone() for n, p in head.named_parameters() if p.grad is not None}
    return out.detach(), grads


def assert_grads_close(got, want, rtol=1e-4):
    assert got.keys() == want.keys()
    for name, ref in want.items():
        err = (got[name] - ref).norm() / ref.norm().clamp_min(1e-30)
        assert err < rtol, f"{name}: relative gradient error {float(err):.2e}"
        scale = ref.abs().max()
        assert (got[name] - ref).abs().max() <= rtol * scale + 1e-12, name


# Cloud 0 has > 512 level-0 rows, so the 512-row CPU chunks at width 1024 split it; cloud 2 has no
# point at level 4 (a level may be empty for a cloud as long as the cloud is not).
LENGTHS = [[1100, 300, 40], [250, 70, 12], [60, 20, 5], [15, 5, 2], [4, 2, 0]]


@pytest.mark.parametrize("levels", [(0, 1, 2, 3, 4), (2, 3, 4)])
def test_head_equals_concatenation_reference_with_gradients(levels):
    torch.manual_seed(0)
    cfg = PlaceHeadConfig(levels=levels, level_dims=PAPER_DIMS, num_clusters=64, out_dim=256)
    head = PlaceHead(cfg)
    # Non-zero projection biases so a wrong bias path shows in the outputs and the gradients.
    with torch.no_grad():
        for module in head.projections.values():
            if not isinstance(module, torch.nn.Identity):
                module.bias.normal_(0.0, 0.1)
    feats, lens = make_taps(LENGTHS, PAPER_DIMS, seed=1)
    weights = torch.randn(3, cfg.out_dim, generator=torch.Generator().manual_seed(2))
    want, want_grads = loss_and_grads(head, reference_head, feats, lens, weights)
    got, got_grads = loss_and_grads(head, PlaceHead.forward, feats, lens, weights)
    torch.testing.assert_close(got, want, atol=1e-5, rtol=0)
    assert_grads_close(got_grads, want_grads)
    expected = {"netvlad.assignment.weight", "netvlad.centres", "netvlad.reduction.bias"}
    expected |= {f"projections.{lvl}.linear.weight" for lvl in levels if lvl != 4}
    expected |= {f"projections.{lvl}.bias" for lvl in levels if lvl != 4}
    assert expected <= got_grads.keys()


def test_head_feature_gradients_match_reference():
    """With a trained encoder (no cache) the taps need gradients too, projected or not."""
    torch.manual_seed(3)
    dims = (4, 6, 8)
    cfg = PlaceHeadConfig(levels=(0, 1, 2), level_dims=dims, num_clusters=3, out_dim=5)
    head = PlaceHead(cfg)
    weights = torch.randn(2, 5)
    grads = []
    for fn in (reference_head, PlaceHead.forward):
        feats, lens = make_taps([[9, 4], [5, 0], [2, 3]], dims, seed=4)
        for f in feats:
            f.requires_grad_(True)
        (fn(head, feats, lens) * weights).sum().backward()
        grads.append([f.grad for f in feats])
    for got, want in zip(grads[1], grads[0], strict=True):
        torch.testing.assert_close(got, want, atol=1e-6, rtol=1e-4)


def test_level_sums_gradcheck_across_chunks(monkeypatch):
    """float64 finite differences through chunks of 2 rows, a projection and an empty cloud."""
    monkeypatch.setattr(netvlad_module, "CPU_CHUNK_ELEMENTS", 2 * 5)
    torch.manual_seed(5)
    net = NetVLAD(feature_dim=5, num_clusters=3, out_dim=2).double()
    g = torch.Generator().manual_seed(6)
    x = torch.randn(7, 4, dtype=torch.float64, generator=g, requires_grad=True)
    w = torch.randn(5, 4, dtype=torch.float64, generator=g, requires_grad=True)
    b = torch.randn(5, dtype=torch.float64, generator=g, requires_grad=True)
    counts = [3, 0, 4]

    def sums(x, w, b, aw, ab):
        return netvlad_module._LevelSums.apply(x, w, b, aw, ab, counts, 0.1, 2)

    aw = net.assignment.weight.detach().clone().requires_grad_(True)
    ab = net.assignment.bias.detach().clone().requires_grad_(True)
    assert torch.autograd.gradcheck(sums, (x, w, b, aw, ab))
    xd = torch.randn(7, 5, dtype=torch.float64, generator=g, requires_grad=True)
    assert torch.autograd.gradcheck(
        lambda x, aw, ab: netvlad_module._LevelSums.apply(x, None, None, aw, ab, counts, 0.0, 2),
        (xd, aw, ab),
    )
    s, m = net.level_sums(xd.detach(), counts)  # chunked through the patched budget
    assert torch.equal(s[1], torch.zeros_like(s[1])) and torch.equal(m[1], torch.zeros(3))


@torch.no_grad()
def test_head_point_order_invariant_and_batch_independent():
    torch.manual_seed(7)
    dims = (8, 16, 32)
    cfg = PlaceHeadConfig(levels=(0, 1, 2), level_dims=dims, num_clusters=4, out_dim=6)
    head = PlaceHead(cfg)
    lengths = [[700, 90, 30], [80, 20, 9], [10, 4, 3]]
    feats, lens = make_taps(lengths, dims, seed=8)
    both = head(feats, lens)
    # Shuffle the points of each cloud within each level.
    shuffled = []
    for f, ls in zip(feats, lengths, strict=True):
        parts = torch.split(f, ls)
        shuffled.append(torch.cat([p[torch.randperm(len(p))] for p in parts]))
    torch.testing.assert_close(head(shuffled, lens), both, atol=1e-6, rtol=1e-5)
    for cloud in range(3):
        alone_feats, alone_lens = [], []
        for lvl in range(3):
            start = sum(lengths[lvl][:cloud])
            alone_feats.append(feats[lvl][start : start + lengths[lvl][cloud]])
            alone_lens.append(torch.tensor([lengths[lvl][cloud]]))
        torch.testing.assert_close(
            head(alone_feats, alone_lens)[0], both[cloud], atol=1e-6, rtol=1e-5
        )


def test_head_rejects_bad_lengths():
    cfg = PlaceHeadConfig(level_dims=(4, 6), levels=(0, 1), num_clusters=2, out_dim=3)
    head = PlaceHead(cfg)
    feats, lens = make_taps([[3, 2], [1, 1]], cfg.level_dims)
    with pytest.raises(ValueError, match="level 1 features have 2 rows but lengths sum to 3"):
        head(feats, [lens[0], torch.tensor([2, 1])])
    with pytest.raises(ValueError, match="different numbers of clouds"):
        head([feats[0], feats[1][:1]], [lens[0], torch.tensor([1])])
    with pytest.raises(ValueError, match="at least one point"):
        head([feats[0][:3], feats[1][:1]], [torch.tensor([3, 0]), torch.tensor([1, 0])])
    with pytest.raises(ValueError, match="negative"):
        head([feats[0][:3], feats[1]], [torch.tensor([4, -1]), lens[1]])
