"""CGiS-Net's place-recognition head: multi-level projection, concatenation over points, NetVLAD.

SPEC Part 2 C.2: the features of the chosen encoder levels are each mapped to a common width by
`Linear(C_l, width) + bias + LeakyReLU(0.1)` (no BatchNorm) — except a level that already has that
width, used as is — and the projected sets of all levels form one point set per cloud.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import nn

from cgisnet.models.netvlad import NetVLAD


@dataclass(frozen=True)
class PlaceHeadConfig:
    """Which encoder levels feed the head and how wide everything is."""

    levels: tuple[int, ...] = (0, 1, 2, 3, 4)
    """Encoder levels whose taps feed the head (0 = finest); the paper's 'w/o geometry' is (2, 3, 4)."""
    level_dims: tuple[int, ...] = (64, 128, 256, 512, 1024)
    """Channel width of every encoder tap, indexed by level."""
    num_clusters: int = 64
    """NetVLAD clusters K."""
    out_dim: int = 256
    """Descriptor size."""
    negative_slope: float = 0.1
    """LeakyReLU slope of the projections."""

    @property
    def width(self) -> int:
        """Common width = the widest of the chosen levels."""
        return max(self.level_dims[lvl] for lvl in self.levels)


class LevelProjection(nn.Module):
    """`Linear(in, out, bias=False)` + a zero-initialised bias + LeakyReLU (a Unary block without BN)."""

    def __init__(self, in_dim: int, out_dim: int, negative_slope: float) -> None:
        super().__init__()
        self.linear = nn.Linear(in_dim, out_dim, bias=False)
        self.bias = nn.Parameter(torch.zeros(out_dim))
        self.act = nn.LeakyReLU(negative_slope)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.linear(x) + self.bias)


class PlaceHead(nn.Module):
    """Level taps `[(N_l, C_l)]` + per-level lengths `[(B,)]` -> unit descriptors (B, out_dim)."""

    def __init__(self, cfg: PlaceHeadConfig = PlaceHeadConfig()) -> None:
        super().__init__()
        self.cfg = cfg
        width = cfg.width
        self.projections = nn.ModuleDict(
            {
                str(lvl): LevelProjection(cfg.level_dims[lvl], width, cfg.negative_slope)
                if cfg.level_dims[lvl] != width
                else nn.Identity()
                for lvl in cfg.levels
            }
        )
        self.netvlad = NetVLAD(width, cfg.num_clusters, cfg.out_dim)

    def forward(
        self, level_features: Sequence[torch.Tensor], level_lengths: Sequence[torch.Tensor]
    ) -> torch.Tensor:
        chunks: list[list[torch.Tensor]] = []
        for lvl in self.cfg.levels:
            projected = self.projections[str(lvl)](level_features[lvl])
            chunks.append(list(torch.split(projected, level_lengths[lvl].tolist())))
        # One set per cloud: its points of every chosen level (NetVLAD ignores the order).
        per_cloud = [torch.cat(parts) for parts in zip(*chunks, strict=True)]
        lengths = torch.tensor([len(p) for p in per_cloud], device=per_cloud[0].device)
        return self.netvlad(torch.cat(per_cloud), lengths)
