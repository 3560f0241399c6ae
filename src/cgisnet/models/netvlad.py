"""NetVLAD over packed point sets (SPEC Part 2 C.3).

Aggregators follow one contract: `features (ΣN, D), lengths (B,) -> (B, D_out)`, where the rows of
`features` are the points of cloud 0, then cloud 1, … (`lengths[b]` rows each).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class NetVLAD(nn.Module):
    """Soft-assignment VLAD with intra- and global L2, a linear reduction and a final L2.

    As CGiS-Net: assignment `Linear(D, K)` with bias and no BatchNorm, centres `N(0, 1)/√D`, residuals
    `Σ a_ik (x_i − c_k)`, L2 over D per cluster, flatten row-major (index d·K + k), L2,
    `Linear(D·K, out_dim)` with bias, L2. No gating.
    """

    def __init__(self, feature_dim: int = 1024, num_clusters: int = 64, out_dim: int = 256) -> None:
        super().__init__()
        self.feature_dim = feature_dim
        self.num_clusters = num_clusters
        self.out_dim = out_dim
        self.assignment = nn.Linear(feature_dim, num_clusters, bias=True)
        self.centres = nn.Parameter(torch.randn(feature_dim, num_clusters) / feature_dim**0.5)
        self.reduction = nn.Linear(feature_dim * num_clusters, out_dim, bias=True)

    def vlad(self, features: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        """The normalised (B, D·K) VLAD vectors before the reduction."""
        if features.shape[0] != int(lengths.sum()):
            raise ValueError(
                f"features have {features.shape[0]} rows but lengths sum to {int(lengths.sum())}"
            )
        if torch.any(lengths <= 0):
            raise ValueError(
                f"every cloud needs at least one point, got lengths {lengths.tolist()}"
            )
        assign = torch.softmax(self.assignment(features), dim=1)  # (ΣN, K)
        vlads = []
        for x, a in zip(
            torch.split(features, lengths.tolist()),
            torch.split(assign, lengths.tolist()),
            strict=True,
        ):
            v = x.T @ a - self.centres * a.sum(dim=0, keepdim=True)  # (D, K)
            vlads.append(v)
        v = torch.stack(vlads)  # (B, D, K)
        v = F.normalize(v, p=2, dim=1)
        v = F.normalize(v.reshape(v.shape[0], -1), p=2, dim=1)
        return v

    def forward(self, features: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        return F.normalize(self.reduction(self.vlad(features, lengths)), p=2, dim=1)
