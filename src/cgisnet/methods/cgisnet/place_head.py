"""CGiS-Net's place-recognition head: multi-level projection, concatenation over points, NetVLAD.

docs/paper.md C.2: the features of the chosen encoder levels are each mapped to a common width by
`Linear(C_l, width) + bias + LeakyReLU(0.1)` (no BatchNorm) — except a level that already has that
width, used as is — and the projected sets of all levels form one point set per cloud.

That set is never materialised: NetVLAD's sums over points are taken per level (projection fused
in, `NetVLAD.level_sums`) and added, which equals NetVLAD of the concatenation (up to rounding).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import torch
from torch import nn

from cgisnet.models.netvlad import NetVLAD, Projection, check_lengths


@dataclass(frozen=True)
class PlaceHeadConfig:
    """Which encoder levels feed the head and how wide everything is."""

    levels: tuple[int, ...] = (0, 1, 2, 3, 4)
    """Encoder levels whose taps feed the head (0 = finest); the paper's 'w/o geometry' is (2, 3, 4)."""
    level_dims: tuple[int, ...] | None = None
    """Channel width of every encoder tap, indexed by level; None in a training config, where it
    is the encoder's (`with_level_dims`)."""
    num_clusters: int = 64
    """NetVLAD clusters K."""
    out_dim: int = 256
    """Descriptor size."""
    negative_slope: float = 0.1
    """LeakyReLU slope of the projections."""

    def __post_init__(self) -> None:
        if self.num_clusters < 1 or self.out_dim < 1:
            raise ValueError(
                f"num_clusters and out_dim must be >= 1, got {self.num_clusters}, {self.out_dim}"
            )
        # The upper bound is the encoder's depth, checked by `with_level_dims`.
        levels = self.levels
        if not levels or any(lvl < 0 for lvl in levels) or len(set(levels)) != len(levels):
            raise ValueError(
                f"levels must be distinct level indices >= 0 (one at least), got {levels}"
            )
        if self.level_dims is not None and any(d < 1 for d in self.level_dims):
            raise ValueError(f"level_dims must all be >= 1, got {self.level_dims}")

    @property
    def width(self) -> int:
        """Common width = the widest of the chosen levels."""
        if self.level_dims is None:
            raise ValueError("PlaceHeadConfig.level_dims is not set (use with_level_dims)")
        return max(self.level_dims[lvl] for lvl in self.levels)

    def with_level_dims(self, level_dims: Sequence[int]) -> PlaceHeadConfig:
        """This config for an encoder whose taps have these widths (checks the levels exist)."""
        bad = [lvl for lvl in self.levels if not 0 <= lvl < len(level_dims)]
        if bad:
            raise ValueError(f"head levels {bad} do not exist (the encoder has {len(level_dims)})")
        return replace(self, level_dims=tuple(int(d) for d in level_dims))


class LevelProjection(nn.Module):
    """`Linear(in, out, bias=False)` + a zero-initialised bias + LeakyReLU (a Unary block without BN)."""

    def __init__(self, in_dim: int, out_dim: int, negative_slope: float) -> None:
        super().__init__()
        self.linear = nn.Linear(in_dim, out_dim, bias=False)
        self.bias = nn.Parameter(torch.zeros(out_dim))
        self.act = nn.LeakyReLU(negative_slope)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.linear(x) + self.bias)

    def as_projection(self) -> Projection:
        """`(weight, bias, negative_slope)` for `NetVLAD.level_sums`, which applies it fused."""
        return self.linear.weight, self.bias, float(self.act.negative_slope)


class PlaceHead(nn.Module):
    """Level taps `[(N_l, C_l)]` + per-level lengths `[(B,)]` -> unit descriptors (B, out_dim)."""

    def __init__(self, cfg: PlaceHeadConfig) -> None:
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

    @torch.no_grad()
    def init_clusters(
        self, level_features: Sequence[torch.Tensor | None], rows: int, seed: int
    ) -> float:
        """`NetVLAD.init_from_features` on the projected points of every head level, `rows`
        drawn per level (all of a level with fewer); the projections keep their init. Returns α."""
        gen = torch.Generator().manual_seed(seed)
        sample = []
        for lvl in self.cfg.levels:
            x = level_features[lvl]
            if x is None or x.shape[0] == 0:
                raise ValueError(f"cluster init: no features of level {lvl}")
            pick = torch.randperm(x.shape[0], generator=gen)[:rows].to(x.device)
            module = self.projections[str(lvl)]
            sample.append(module(x[pick]))
        return self.netvlad.init_from_features(torch.cat(sample), seed)

    def forward(
        self, level_features: Sequence[torch.Tensor], level_lengths: Sequence[torch.Tensor]
    ) -> torch.Tensor:
        counts: dict[int, list[int]] = {}
        for lvl in self.cfg.levels:
            counts[lvl] = check_lengths(
                level_features[lvl].shape[0], level_lengths[lvl], f"level {lvl} features"
            )
        num_clouds = {len(c) for c in counts.values()}
        if len(num_clouds) != 1:
            raise ValueError(
                f"levels {list(counts)} describe different numbers of clouds: "
                f"{[len(c) for c in counts.values()]}"
            )
        totals = [sum(per_cloud) for per_cloud in zip(*counts.values(), strict=True)]
        if min(totals) <= 0:
            raise ValueError(f"every cloud needs at least one point, got lengths {totals}")
        sums = mass = None
        for lvl in self.cfg.levels:
            module = self.projections[str(lvl)]
            projection = module.as_projection() if isinstance(module, LevelProjection) else None
            s, m = self.netvlad.level_sums(level_features[lvl], counts[lvl], projection)
            sums, mass = (s, m) if sums is None else (sums + s, mass + m)
        return self.netvlad.descriptor_from_sums(sums, mass)
