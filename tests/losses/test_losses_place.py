"""Lazy triplet / quadruplet losses against per-tuple loops."""

from __future__ import annotations

import math

import torch

from cgisnet.losses.place import lazy_quadruplet_loss, lazy_triplet_loss


def dist(u, v):
    return math.sqrt(sum((float(a) - float(b)) ** 2 for a, b in zip(u, v, strict=True)))


def quadruplet_by_loop(a, ps, ns, other, alpha=0.5, beta=0.2):
    d_pos = min(dist(a, p) for p in ps)
    trip = max(max(0.0, alpha + d_pos - dist(a, n)) for n in ns)
    quad = max(max(0.0, beta + d_pos - dist(other, n)) for n in ns)
    return trip, trip + quad


def test_losses_match_loops_over_a_batch_of_tuples():
    g = torch.Generator().manual_seed(0)
    t, p, m, d = 5, 2, 6, 8
    a = torch.nn.functional.normalize(torch.randn(t, d, generator=g), dim=1)
    pos = torch.nn.functional.normalize(torch.randn(t, p, d, generator=g), dim=2)
    neg = torch.nn.functional.normalize(torch.randn(t, m, d, generator=g), dim=2)
    other = torch.nn.functional.normalize(torch.randn(t, d, generator=g), dim=1)
    trip = lazy_triplet_loss(a, pos, neg)
    quad = lazy_quadruplet_loss(a, pos, neg, other)
    for i in range(t):
        want_trip, want_quad = quadruplet_by_loop(a[i], pos[i], neg[i], other[i])
        assert abs(float(trip[i]) - want_trip) < 1e-5
        assert abs(float(quad[i]) - want_quad) < 1e-5


def test_margins_and_zero_loss_when_separated():
    a = torch.tensor([[0.0, 0.0]])
    pos = torch.tensor([[[0.1, 0.0], [3.0, 0.0]]])  # best positive 0.1 away
    neg = torch.tensor([[[5.0, 0.0], [0.0, 5.0]]])
    other = torch.tensor([[-5.0, -5.0]])
    assert float(lazy_triplet_loss(a, pos, neg)) == 0.0
    assert float(lazy_quadruplet_loss(a, pos, neg, other)) == 0.0
    close_neg = torch.tensor([[[0.3, 0.0], [0.0, 5.0]]])
    # 0.5 + 0.1 - 0.3 = 0.3 from the triplet term
    assert abs(float(lazy_triplet_loss(a, pos, close_neg)) - 0.3) < 1e-6
    assert abs(float(lazy_triplet_loss(a, pos, close_neg, margin=0.9)) - 0.7) < 1e-6


def test_gradient_is_finite_when_anchor_equals_positive():
    a = torch.zeros(1, 3, requires_grad=True)
    pos = torch.zeros(1, 2, 3)
    neg = torch.full((1, 2, 3), 0.1)
    loss = lazy_quadruplet_loss(a, pos, neg, torch.zeros(1, 3))
    loss.sum().backward()
    assert torch.isfinite(a.grad).all()
