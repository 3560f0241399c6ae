"""MinkLoc3D's batch-hard triplet loss against a plain loop over anchors."""

from __future__ import annotations

import math

import pytest
import torch

from cgisnet.losses.batch_hard_triplet import BatchHardTripletConfig, batch_hard_triplet_loss


def loop_loss(x: torch.Tensor, pos, neg, margin: float, swap: bool):
    """(objective, {anchor: loss}) by the formula, one anchor at a time (differentiable)."""
    b = len(x)

    def d(i, j):
        return torch.sqrt(sum((x[i, k] - x[j, k]) ** 2 for k in range(x.shape[1])))

    per = {}
    for a in range(b):
        ps = [j for j in range(b) if pos[a][j]]
        ns = [j for j in range(b) if neg[a][j]]
        if not ps or not ns:
            continue
        dist = {j: float(d(a, j).detach()) for j in ps + ns}
        p = max(ps, key=lambda j: (dist[j], -j))  # farthest, the first on ties
        n = min(ns, key=lambda j: (dist[j], j))  # nearest, the first on ties
        d_an = torch.minimum(d(a, n), d(p, n)) if swap else d(a, n)
        per[a] = torch.clamp(d(a, p) - d_an + margin, min=0)
    active = [v for v in per.values() if float(v.detach()) > 0]
    objective = sum(active) / len(active) if active else torch.zeros((), dtype=x.dtype)
    return objective, per


def random_case(seed: int, b: int = 9, dim: int = 4):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(b, dim, generator=g, dtype=torch.float64)
    labels = torch.randint(0, 3, (b,), generator=g)
    same = labels[:, None] == labels[None, :]
    unknown = torch.rand(b, b, generator=g) < 0.2  # pairs that are neither
    unknown = unknown | unknown.T
    eye = torch.eye(b, dtype=torch.bool)
    pos = same & ~eye & ~unknown
    neg = ~same & ~unknown
    return x, pos, neg


@pytest.mark.parametrize("swap", [True, False])
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_matches_the_loop_in_value_and_gradient(seed, swap):
    x, pos, neg = random_case(seed)
    cfg = BatchHardTripletConfig(margin=0.6, swap=swap)
    x1 = x.clone().requires_grad_(True)
    result = batch_hard_triplet_loss(x1, pos, neg, cfg)
    x2 = x.clone().requires_grad_(True)
    objective, per = loop_loss(x2, pos.tolist(), neg.tolist(), cfg.margin, swap)
    assert result.anchors.tolist() == sorted(per)
    torch.testing.assert_close(result.per_anchor, torch.stack([per[a] for a in sorted(per)]))
    torch.testing.assert_close(result.loss, objective)
    if float(objective.detach()) > 0:
        result.loss.backward()
        objective.backward()
        torch.testing.assert_close(x1.grad, x2.grad)


def test_mean_over_the_non_zero_triplets_only():
    # anchor 0: positive 1 at distance 1, negative 2 at 3 → inactive with margin 0.5;
    # anchor 3: positive 4 at distance 2, negative 5 at 1 → 2 − 1 + 0.5 = 1.5 (swap: d(4, 5) = 3)
    x = torch.tensor([[0.0], [1.0], [3.0], [10.0], [12.0], [9.0]], dtype=torch.float64)
    pos = torch.zeros(6, 6, dtype=torch.bool)
    neg = torch.zeros(6, 6, dtype=torch.bool)
    pos[0, 1] = pos[3, 4] = neg[0, 2] = neg[3, 5] = True
    result = batch_hard_triplet_loss(x, pos, neg, BatchHardTripletConfig(margin=0.5))
    assert result.anchors.tolist() == [0, 3]
    torch.testing.assert_close(result.per_anchor, torch.tensor([0.0, 1.5], dtype=torch.float64))
    assert math.isclose(result.loss.item(), 1.5)  # not (0 + 1.5) / 2


def test_no_active_triplet_gives_zero_with_a_graph_and_identical_points_are_finite():
    x = torch.zeros(4, 3, requires_grad=True)  # every distance 0: the hinge is the margin
    pos = torch.tensor([[0, 1, 0, 0], [1, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]], dtype=torch.bool)
    neg = ~pos & ~torch.eye(4, dtype=torch.bool)
    result = batch_hard_triplet_loss(x, pos, neg)
    result.loss.backward()
    assert math.isclose(result.loss.item(), 0.2, rel_tol=1e-6) and torch.isfinite(x.grad).all()
    far = torch.tensor([[0.0], [0.0], [5.0], [5.0]], requires_grad=True)
    zero = batch_hard_triplet_loss(far, pos, neg)
    zero.loss.backward()
    assert zero.loss.item() == 0.0 and torch.equal(far.grad, torch.zeros_like(far))


def test_refuses_bad_shapes_and_contradicting_masks():
    x = torch.zeros(3, 2)
    mask = torch.ones(3, 3, dtype=torch.bool)
    with pytest.raises(ValueError, match="both"):
        batch_hard_triplet_loss(x, mask, mask)
    with pytest.raises(ValueError, match="masks"):
        batch_hard_triplet_loss(x, mask[:2], mask[:2])
    with pytest.raises(ValueError, match="margin"):
        BatchHardTripletConfig(margin=-1)
