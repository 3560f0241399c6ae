"""PointNetVLAD's lazy quadruplet loss (squared L2) against a plain loop."""

from __future__ import annotations

import pytest
import torch

from cgisnet.losses.quadruplet_squared import lazy_quadruplet_squared_loss


def sq(a: list[float], b: list[float]) -> float:
    return sum((x - y) ** 2 for x, y in zip(a, b, strict=True))


def loss_by_loops(q, pos, neg, other, m1, m2, positive):
    """docs/paper.md K3.3 for one query, with Python loops."""
    d_pos = [sq(q, p) for p in pos]
    dp = max(d_pos) if positive == "hardest" else min(d_pos)
    first = max(max(m1 + dp - sq(q, n), 0.0) for n in neg)
    second = max(max(m2 + dp - sq(other, n), 0.0) for n in neg)
    return first + second


@pytest.mark.parametrize("positive", ["hardest", "best"])
def test_loss_matches_loops(positive):
    g = torch.Generator().manual_seed(0)
    t, p, m, d = 5, 2, 6, 4
    # Small scale so that some hinges are active and some are not.
    q, pos = torch.randn(t, d, generator=g) * 0.3, torch.randn(t, p, d, generator=g) * 0.3
    neg, other = torch.randn(t, m, d, generator=g) * 0.3, torch.randn(t, d, generator=g) * 0.3
    got = lazy_quadruplet_squared_loss(q, pos, neg, other, 0.5, 0.2, positive)
    want = torch.tensor(
        [
            loss_by_loops(q[i].tolist(), pos[i].tolist(), neg[i].tolist(), other[i].tolist(),
                          0.5, 0.2, positive)
            for i in range(t)
        ]
    )  # fmt: skip
    torch.testing.assert_close(got, want, atol=1e-6, rtol=1e-5)
    assert 0 < int((got > 0).sum()) <= t


def test_hardest_and_best_positive_differ_and_hinges_vanish_when_separated():
    q = torch.zeros(1, 2)
    pos = torch.tensor([[[0.1, 0.0], [0.5, 0.0]]])  # squared distances 0.01 and 0.25
    neg = torch.tensor([[[0.0, 0.6], [0.0, -0.6]]])  # 0.36 from q
    other = torch.tensor([[3.0, 0.0]])  # 9.36 from both negatives
    best = lazy_quadruplet_squared_loss(q, pos, neg, other, positive="best")
    hardest = lazy_quadruplet_squared_loss(q, pos, neg, other, positive="hardest")
    torch.testing.assert_close(best, torch.tensor([0.5 + 0.01 - 0.36]))
    torch.testing.assert_close(hardest, torch.tensor([0.5 + 0.25 - 0.36]))
    far = lazy_quadruplet_squared_loss(q, pos, neg * 10, other, positive="hardest")
    assert float(far) == 0.0


def test_loss_rejects_bad_shapes_and_choice():
    with pytest.raises(ValueError, match="expected anchor"):
        lazy_quadruplet_squared_loss(torch.zeros(2), torch.zeros(2, 1, 2), torch.zeros(2, 1, 2),
                                     torch.zeros(2, 2))  # fmt: skip
    with pytest.raises(ValueError, match="positive must be"):
        lazy_quadruplet_squared_loss(torch.zeros(1, 2), torch.zeros(1, 1, 2), torch.zeros(1, 1, 2),
                                     torch.zeros(1, 2), positive="mean")  # fmt: skip
