"""Place-recognition losses of CGiS-Net (docs/paper.md D.2): lazy triplet and lazy quadruplet.

Distances are plain Euclidean (square root taken), the best (closest) positive is used, and the
hinge is maximised over negatives ("lazy"). Inputs are batched over T tuples:
`anchor (T, D)`, `positives (T, P, D)`, `negatives (T, M, D)`, `other_negative (T, D)`.
The result is one loss per tuple, (T,); the official code trains on one tuple per step.
"""

from __future__ import annotations

import torch


def _distances(anchor: torch.Tensor, others: torch.Tensor) -> torch.Tensor:
    """(T, D), (T, M, D) -> (T, M) Euclidean distances."""
    return torch.linalg.vector_norm(others - anchor[:, None, :], dim=-1)


def best_positive_distance(anchor: torch.Tensor, positives: torch.Tensor) -> torch.Tensor:
    """δ⁺: distance from each anchor to its closest positive, (T,)."""
    return _distances(anchor, positives).min(dim=1).values


def lazy_triplet_loss(
    anchor: torch.Tensor,
    positives: torch.Tensor,
    negatives: torch.Tensor,
    margin: float = 0.5,
) -> torch.Tensor:
    """max_j [margin + δ⁺ − ‖a − n_j‖]₊ per tuple."""
    d_pos = best_positive_distance(anchor, positives)
    d_neg = _distances(anchor, negatives)
    return torch.clamp(margin + d_pos[:, None] - d_neg, min=0).max(dim=1).values


def lazy_quadruplet_loss(
    anchor: torch.Tensor,
    positives: torch.Tensor,
    negatives: torch.Tensor,
    other_negative: torch.Tensor,
    margin: float = 0.5,
    second_margin: float = 0.2,
) -> torch.Tensor:
    """Lazy triplet + max_k [second_margin + δ⁺ − ‖n* − n_k‖]₊ per tuple."""
    d_pos = best_positive_distance(anchor, positives)
    d_other = _distances(other_negative, negatives)
    second = torch.clamp(second_margin + d_pos[:, None] - d_other, min=0).max(dim=1).values
    return lazy_triplet_loss(anchor, positives, negatives, margin) + second
