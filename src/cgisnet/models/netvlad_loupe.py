"""NetVLADLoupe: PointNetVLAD's NetVLAD layer (BatchNorm'd soft assignment, reduction, gating).

docs/paper.md K3.2, [PNV] `NetVLADLoupe` (and the NetVLAD of DH3D's global branch, which adds a
per-point attention weight and a final L2). For one cloud X (N, D):

1. `act = softmax_K(BN_K(X·W))` — W (D, K); the BatchNorm1d(K) runs over every point of the batch
   (so in training mode a cloud's descriptor depends on the batch, as in [PNV]); without BatchNorm
   a bias `b` (K) is added instead.
2. `act_ik ← act_ik · w_i` with the optional per-point `weights` w (DH3D's attention; None = 1).
3. `a = (Σ_i act_ik) · C₂` (D, K) and `VLAD = (actᵀX)ᵀ − a` (D, K).
4. L2 over D for each cluster, flatten row-major (index d·K + k), L2.
5. `v = VLAD·H` (D·K → output_dim), then BatchNorm1d(output_dim) (a bias without BatchNorm).
6. Context gating: `v ← v ⊙ sigmoid(BN(v·G))` (a bias instead of BN without BatchNorm).
7. `final_l2`: L2 at the end. [PNV] has none (False); DH3D has one.

Initialisations as [PNV]: W, C₂, H are N(0, 1)/√D and G is N(0, 1)/√output_dim (the BatchNorms
make the scale of H irrelevant in training).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class ContextGating(nn.Module):
    """`v ⊙ sigmoid(BN(v·G))` (or `v ⊙ sigmoid(v·G + b)` without BatchNorm)."""

    def __init__(self, dim: int, add_batch_norm: bool = True) -> None:
        super().__init__()
        self.gating_weights = nn.Parameter(torch.randn(dim, dim) / dim**0.5)
        if add_batch_norm:
            self.bn = nn.BatchNorm1d(dim)
            self.register_parameter("gating_biases", None)
        else:
            self.bn = None
            self.gating_biases = nn.Parameter(torch.randn(dim) / dim**0.5)

    def forward(self, v: torch.Tensor) -> torch.Tensor:
        gates = v @ self.gating_weights
        gates = self.bn(gates) if self.bn is not None else gates + self.gating_biases
        return v * torch.sigmoid(gates)


class NetVLADLoupe(nn.Module):
    """(B, N, D) point features (+ optional (B, N) point weights) → (B, output_dim)."""

    def __init__(
        self,
        feature_dim: int,
        num_clusters: int = 64,
        output_dim: int = 256,
        gating: bool = True,
        add_batch_norm: bool = True,
        final_l2: bool = False,
    ) -> None:
        super().__init__()
        if feature_dim < 1 or num_clusters < 1 or output_dim < 1:
            raise ValueError(
                "feature_dim, num_clusters and output_dim must be >= 1, got "
                f"{feature_dim}, {num_clusters}, {output_dim}"
            )
        self.feature_dim = feature_dim
        self.num_clusters = num_clusters
        self.output_dim = output_dim
        self.final_l2 = final_l2
        scale = 1.0 / feature_dim**0.5
        self.cluster_weights = nn.Parameter(torch.randn(feature_dim, num_clusters) * scale)
        self.cluster_weights2 = nn.Parameter(torch.randn(feature_dim, num_clusters) * scale)
        self.hidden1_weights = nn.Parameter(
            torch.randn(feature_dim * num_clusters, output_dim) * scale
        )
        if add_batch_norm:
            self.bn1 = nn.BatchNorm1d(num_clusters)
            self.bn2 = nn.BatchNorm1d(output_dim)
            self.register_parameter("cluster_biases", None)
            self.register_parameter("hidden1_biases", None)
        else:
            self.bn1 = None
            self.bn2 = None
            self.cluster_biases = nn.Parameter(torch.randn(num_clusters) * scale)
            self.hidden1_biases = nn.Parameter(torch.zeros(output_dim))
        self.gating = ContextGating(output_dim, add_batch_norm) if gating else None

    def assignment(self, x: torch.Tensor) -> torch.Tensor:
        """Soft assignments (B, N, K) of the points of `x` (B, N, D), before any point weights."""
        b, n, _ = x.shape
        act = x @ self.cluster_weights  # (B, N, K)
        if self.bn1 is not None:
            # BatchNorm1d over all B·N points at once, as [PNV] (one statistic per cluster).
            act = self.bn1(act.reshape(b * n, self.num_clusters)).reshape(b, n, -1)
        else:
            act = act + self.cluster_biases
        return torch.softmax(act, dim=-1)

    def vlad(self, x: torch.Tensor, weights: torch.Tensor | None = None) -> torch.Tensor:
        """The normalised (B, D·K) VLAD vectors before the reduction."""
        if x.ndim != 3 or x.shape[2] != self.feature_dim or x.shape[1] < 1:
            raise ValueError(
                f"expected features (B, N >= 1, {self.feature_dim}), got {tuple(x.shape)}"
            )
        act = self.assignment(x)
        if weights is not None:
            if weights.shape != x.shape[:2]:
                raise ValueError(
                    f"weights must have shape {tuple(x.shape[:2])}, got {tuple(weights.shape)}"
                )
            act = act * weights.unsqueeze(-1)
        a = act.sum(dim=1).unsqueeze(1) * self.cluster_weights2  # (B, D, K)
        vlad = act.transpose(1, 2) @ x  # (B, K, D)
        vlad = vlad.transpose(1, 2) - a  # (B, D, K)
        vlad = F.normalize(vlad, p=2, dim=1)
        return F.normalize(vlad.reshape(x.shape[0], -1), p=2, dim=1)

    def forward(self, x: torch.Tensor, weights: torch.Tensor | None = None) -> torch.Tensor:
        v = self.vlad(x, weights) @ self.hidden1_weights
        v = self.bn2(v) if self.bn2 is not None else v + self.hidden1_biases
        if self.gating is not None:
            v = self.gating(v)
        return F.normalize(v, p=2, dim=1) if self.final_l2 else v
