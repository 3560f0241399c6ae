"""MinkLoc3D's batch-hard triplet loss with positive / negative masks (docs/paper.md K4.2, [ML1]).

For a batch of descriptors x_1..x_B (not normalised) and boolean masks P (i, j positive) and
N (i, j negative), with d the plain Euclidean distance:

- every row i that has at least one positive and one negative is an anchor a;
- its hardest positive p = argmax_{j ∈ P_a} d(a, j) and hardest negative n = argmin_{j ∈ N_a}
  d(a, j) (ties: the lowest index);
- the triplet loss ℓ_a = [d(a, p) − d̃ + margin]₊ with, under `swap` (the distance swap of
  pytorch-metric-learning's `TripletMarginLoss(swap=True)`), d̃ = min(d(a, n), d(p, n)), else
  d̃ = d(a, n);
- the objective is the mean of the non-zero ℓ_a (`AvgNonZeroReducer`), 0 when all are zero.

The mining is not differentiated (indices only); the distances of the chosen pairs are
recomputed with gradients. A zero distance gets a zero gradient (`vector_norm`'s convention).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class BatchHardTripletConfig:
    """[ML1]'s `BatchHardTripletMarginLoss` (the loss the CGiS authors name "Hard Triplet")."""

    margin: float = 0.2
    """Hinge margin on Euclidean distances ([ML1]: 0.2)."""
    swap: bool = True
    """Use min(d(a, n), d(p, n)) as the negative distance ([ML1]: True)."""

    def __post_init__(self) -> None:
        if not self.margin >= 0:
            raise ValueError(f"margin must be >= 0, got {self.margin}")


@dataclass(frozen=True)
class BatchHardResult:
    """One batch's loss and what it is made of."""

    loss: torch.Tensor
    """The objective (scalar): mean of the non-zero anchor losses, 0 if none."""
    per_anchor: torch.Tensor
    """(A,) triplet loss of each anchor (rows with a positive and a negative), ≥ 0."""
    anchors: torch.Tensor
    """(A,) row index of each anchor."""
    positives: torch.Tensor
    """(A,) its hardest positive."""
    negatives: torch.Tensor
    """(A,) its hardest negative."""


def pair_distance(x: torch.Tensor, i: torch.Tensor, j: torch.Tensor) -> torch.Tensor:
    """Euclidean distances ‖x_i − x_j‖ of index pairs, (len(i),)."""
    return torch.linalg.vector_norm(x[i] - x[j], dim=1)


def hardest_pairs(
    x: torch.Tensor, positive_mask: torch.Tensor, negative_mask: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(anchors, hardest positives, hardest negatives) under the masks (module docstring)."""
    with torch.no_grad():
        d = torch.cdist(x.detach().double(), x.detach().double())
        keep = positive_mask.any(dim=1) & negative_mask.any(dim=1)
        far = torch.where(positive_mask, d, torch.full_like(d, -1.0)).argmax(dim=1)
        near = torch.where(negative_mask, d, torch.full_like(d, torch.inf)).argmin(dim=1)
    anchors = torch.nonzero(keep).reshape(-1)
    return anchors, far[anchors], near[anchors]


def batch_hard_triplet_loss(
    x: torch.Tensor,
    positive_mask: torch.Tensor,
    negative_mask: torch.Tensor,
    cfg: BatchHardTripletConfig = BatchHardTripletConfig(),
) -> BatchHardResult:
    """The loss of descriptors `x` (B, D) with boolean (B, B) masks (module docstring)."""
    b = x.shape[0]
    if x.ndim != 2 or positive_mask.shape != (b, b) or negative_mask.shape != (b, b):
        raise ValueError(
            f"expected x (B, D) and (B, B) masks, got {tuple(x.shape)}, "
            f"{tuple(positive_mask.shape)}, {tuple(negative_mask.shape)}"
        )
    if bool((positive_mask & negative_mask).any()):
        raise ValueError("a pair cannot be both positive and negative")
    pos_mask = positive_mask.to(device=x.device, dtype=torch.bool)
    neg_mask = negative_mask.to(device=x.device, dtype=torch.bool)
    a, p, n = hardest_pairs(x, pos_mask, neg_mask)
    d_ap, d_an = pair_distance(x, a, p), pair_distance(x, a, n)
    if cfg.swap:
        d_an = torch.minimum(d_an, pair_distance(x, p, n))
    per_anchor = torch.clamp(d_ap - d_an + cfg.margin, min=0)
    active = per_anchor > 0
    count = int(active.sum())
    loss = per_anchor.sum() / count if count else per_anchor.sum() * 0.0
    return BatchHardResult(loss, per_anchor, a, p, n)
