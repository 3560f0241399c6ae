"""The image NetVLAD baseline's losses: [NV]'s triplet, or CGiS-Net's lazy quadruplet."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from cgisnet.data.tuples import PlaceTuple
from cgisnet.losses.place import lazy_quadruplet_loss
from cgisnet.methods.netvlad.presets import NetVLADTrainConfig


def netvlad_triplet_loss(
    anchor: torch.Tensor, positives: torch.Tensor, negatives: torch.Tensor, margin: float
) -> torch.Tensor:
    """[NV]'s loss per tuple, (T,): `TripletMarginLoss(margin, p=2)` of (anchor, best positive,
    n_j) averaged over the negatives j; the best positive is the one closest to the anchor in
    descriptor space ([NV] picks it in its feature cache). Shapes (T, D), (T, P, D), (T, M, D)."""
    with torch.no_grad():
        best = torch.linalg.vector_norm(positives - anchor[:, None], dim=-1).argmin(dim=1)
    positive = positives[torch.arange(len(anchor), device=anchor.device), best]
    t, m, d = negatives.shape
    losses = F.triplet_margin_loss(
        anchor[:, None].expand(t, m, d).reshape(-1, d),
        positive[:, None].expand(t, m, d).reshape(-1, d),
        negatives.reshape(-1, d),
        margin=margin,
        p=2,
        reduction="none",
    )
    return losses.reshape(t, m).mean(dim=1)


def tuple_members(t: PlaceTuple, kind: str) -> list[int]:
    """The keyframes the loss reads: [a, positives…, negatives…] (+ n* for the quadruplet)."""
    return t.members() if kind == "lazy_quadruplet" else t.members()[:-1]


def tuple_loss(desc: torch.Tensor, rows: torch.Tensor, cfg: NetVLADTrainConfig) -> torch.Tensor:
    """(T,) losses of tuples whose members (T, M) index rows of `desc` (`tuple_members` order)."""
    x = desc[rows]
    p, n = cfg.tuples.num_positives, cfg.tuples.num_negatives
    anchor, pos, neg = x[:, 0], x[:, 1 : 1 + p], x[:, 1 + p : 1 + p + n]
    if cfg.loss.kind == "triplet":
        return netvlad_triplet_loss(anchor, pos, neg, cfg.loss.margin)
    return lazy_quadruplet_loss(anchor, pos, neg, x[:, -1], cfg.loss.margin, cfg.loss.second_margin)
