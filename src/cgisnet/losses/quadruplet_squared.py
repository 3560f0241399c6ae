"""PointNetVLAD's lazy quadruplet loss on SQUARED L2 distances (docs/paper.md K3.3, [PNV]).

For one query q with positives p_i, negatives n_j and the other negative n* (negative to q and to
every n_j), with d = squared Euclidean distance:

    L = max_j [m₁ + d(q, p*) − d(q, n_j)]₊ + max_j [m₂ + d(q, p*) − d(n*, n_j)]₊

m₁ = 0.5, m₂ = 0.2. p* is the **hardest** positive (the farthest, [PNV]'s default
`TRIPLET_USE_BEST_POSITIVES=False`) or the **best** (the closest: the original TF PointNetVLAD
and DH3D), by `positive`. [PNV] averages each term over the queries of a batch; this returns one
loss per query, (T,), whose mean is that. Unlike `losses.place` (CGiS-Net's), nothing here takes
a square root.
"""

from __future__ import annotations

import torch

POSITIVE_CHOICES = ("hardest", "best")
"""Which positive enters both hinges: the farthest ([PNV]) or the closest (TF PNV, DH3D)."""


def squared_distances(anchor: torch.Tensor, others: torch.Tensor) -> torch.Tensor:
    """(T, D), (T, M, D) -> (T, M) squared Euclidean distances."""
    return (others - anchor[:, None, :]).pow(2).sum(dim=-1)


def positive_distance(anchor: torch.Tensor, positives: torch.Tensor, positive: str) -> torch.Tensor:
    """d(q, p*) per query, (T,): the largest ("hardest") or smallest ("best") squared distance."""
    if positive not in POSITIVE_CHOICES:
        raise ValueError(f"positive must be one of {POSITIVE_CHOICES}, got {positive!r}")
    d = squared_distances(anchor, positives)
    return d.max(dim=1).values if positive == "hardest" else d.min(dim=1).values


def lazy_quadruplet_squared_loss(
    anchor: torch.Tensor,
    positives: torch.Tensor,
    negatives: torch.Tensor,
    other_negative: torch.Tensor,
    margin: float = 0.5,
    second_margin: float = 0.2,
    positive: str = "hardest",
) -> torch.Tensor:
    """(T,) losses of queries `anchor` (T, D) with `positives` (T, P, D), `negatives` (T, M, D)
    and `other_negative` (T, D); see the module docstring."""
    if anchor.ndim != 2 or positives.ndim != 3 or negatives.ndim != 3 or other_negative.ndim != 2:
        raise ValueError(
            "expected anchor (T, D), positives (T, P, D), negatives (T, M, D), other (T, D); got "
            f"{tuple(anchor.shape)}, {tuple(positives.shape)}, {tuple(negatives.shape)}, "
            f"{tuple(other_negative.shape)}"
        )
    d_pos = positive_distance(anchor, positives, positive)[:, None]
    triplet = torch.clamp(margin + d_pos - squared_distances(anchor, negatives), min=0)
    second = torch.clamp(
        second_margin + d_pos - squared_distances(other_negative, negatives), min=0
    )
    return triplet.max(dim=1).values + second.max(dim=1).values
