"""Indoor DH3D (FD-SLAM's 6-D variant of DH3D, Du et al. ECCV 2020): the global branch, plain torch.

docs/paper.md K5. A cloud of exactly `num_points` points (xyz + rgb) → a 256-d unit descriptor:

1. kNN (k = 8) on all points; `backbone_local_dilate` → a 128-d local feature per point:
   initconv (conv_pointset over all 6 channels, so colour enters only through neighbourhood
   differences) + BN + ReLU + flex pooling; stage 1 (FlexConv 32→64→64, SE); stage 2 (1×1 conv,
   FPS to `stage2_points`, FlexConv 64→128→128, SE, 3-NN upsampling, concat with the 1×1 output,
   1×1 conv); plus a 1×1 shortcut of stage 1. Positions (kNN, FPS, FlexConv) are xyz only.
2. The global head: FPS to `global_points`, FlexConv 128→256 + BN + ReLU, 3-NN upsampling; a
   per-point attention 256→1024→1 (sigmoid); NetVLAD (`NetVLADLoupe`, on L2-normalised points,
   assignments × attention, FC → 256 + BN, context gating); a final L2.

FPS starts at the point nearest the centroid (DH3D: index 0 of a shuffled cloud), and stage 2 and
the head share one FPS when they sample the same count (DH3D runs the same deterministic op twice).
The network is thus a function of the point set: descriptors do not depend on point order.

Its input rule and describer are `methods.dh3d.describer`; checkpoints are of kind `DH3D_KIND`,
read back by the registry (`methods.point.spec.PointMethod.load`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from itertools import pairwise
from typing import Literal

import torch
import torch.nn.functional as F
from torch import nn

from cgisnet.methods.dh3d.layers import (
    ConvPointSet,
    FlexConv,
    SEBlock,
    farthest_point_sample,
    flex_pool,
    gather,
    interpolate,
    knn,
    point_batch_norm,
    three_nn,
)
from cgisnet.models.netvlad_loupe import NetVLADLoupe

DH3D_KIND = "cgisnet.indoor_dh3d/1"
"""The `kind` of an Indoor DH3D checkpoint."""
DH3D_NAME = "Indoor DH3D"
READS = ("clouds", "points8192")


@dataclass(frozen=True)
class IndoorDH3DConfig:
    """Indoor DH3D's input rule and network widths (defaults: the paper's, docs/paper.md K5.1)."""

    num_points: int = 8192
    """Points per cloud: more → the nearest the centroid, fewer → padded with duplicates."""
    reads: Literal["clouds", "points8192"] = "clouds"
    """What the describer reads (and training loads): the keyframe clouds, or the builder's
    8,192-point clouds (DH3D's rule already applied to them: docs/data-format.md)."""
    use_colour: bool = True
    """6-D input (xyz + rgb, FD-SLAM's variant); False = xyz only (upstream DH3D)."""
    colour_scale: float = 1.0 / 255.0
    """rgb (uint8) × this: [0, 1]. The fork's scaling is not recorded (a choice)."""
    resample_seed: int = 0
    """Mixed with each cloud's key to seed the shuffle / padding of `dh3d_points`."""
    neighbours: int = 8
    """k of every kNN (self included)."""
    stage2_points: int = 1024
    """FPS samples of stage 2 (num_points / 8)."""
    global_points: int = 1024
    """FPS samples of the global head (num_points / 8)."""
    init_dim: int = 32
    """initconv output."""
    stage1_dim: int = 64
    """Stage 1 width (and the 1×1 conv before stage 2)."""
    stage2_dim: int = 128
    """Stage 2 FlexConv width."""
    local_dim: int = 128
    """The local descriptor (backbone output)."""
    global_dim: int = 256
    """The global head's FlexConv output (NetVLAD's feature size D)."""
    attention_dim: int = 1024
    """Hidden width of the attention block."""
    se_reduction: int = 4
    """SE squeeze ratio (64 → 16)."""
    num_clusters: int = 64
    """NetVLAD clusters K."""
    output_dim: int = 256
    """Descriptor length."""
    gating: bool = True
    """Context gating after NetVLAD's FC."""

    def __post_init__(self) -> None:
        widths = (
            self.init_dim,
            self.stage1_dim,
            self.stage2_dim,
            self.local_dim,
            self.global_dim,
            self.attention_dim,
            self.num_clusters,
            self.output_dim,
        )
        if min(widths) < 1 or self.neighbours < 1 or self.se_reduction < 1:
            raise ValueError("widths, clusters, neighbours and se_reduction must be >= 1")
        for name in ("stage1_dim", "stage2_dim"):
            if getattr(self, name) % self.se_reduction:
                raise ValueError(f"{name} must divide by se_reduction {self.se_reduction}")
        for name in ("stage2_points", "global_points"):
            if not self.neighbours <= getattr(self, name) <= self.num_points:
                raise ValueError(f"{name} must lie in [neighbours, num_points]")
        if not self.colour_scale > 0:
            raise ValueError(f"colour_scale must be > 0, got {self.colour_scale}")
        if self.reads not in READS:
            raise ValueError(f"reads must be one of {READS}, got {self.reads!r}")

    @property
    def in_dim(self) -> int:
        return 6 if self.use_colour else 3


class UnitConv(nn.Module):
    """A 1×1 convolution on points (Linear) + BatchNorm + ReLU."""

    def __init__(self, in_dim: int, out_dim: int) -> None:
        super().__init__()
        self.linear, self.bn = nn.Linear(in_dim, out_dim), nn.BatchNorm1d(out_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(point_batch_norm(self.bn, self.linear(x)))


class FlexStack(nn.Module):
    """FlexConvs, each + BatchNorm + ReLU, on one set of positions and neighbourhoods."""

    def __init__(self, dims: Sequence[int]) -> None:
        super().__init__()
        self.convs = nn.ModuleList(FlexConv(a, b) for a, b in pairwise(dims))
        self.bns = nn.ModuleList(nn.BatchNorm1d(d) for d in dims[1:])

    def forward(self, x, xyz, neighbours):
        for conv, bn in zip(self.convs, self.bns, strict=True):
            x = F.relu(point_batch_norm(bn, conv(x, xyz, neighbours)))
        return x


@dataclass
class Sampled:
    """An FPS subset of a batch: its points, their kNN, and the 3-NN upsampling back."""

    index: torch.Tensor  # (B, M) into the full cloud
    xyz: torch.Tensor  # (B, M, 3)
    neighbours: torch.Tensor  # (B, M, K) among the subset
    up_index: torch.Tensor  # (B, N, 3) into the subset
    up_weight: torch.Tensor  # (B, N, 3)


@dataclass
class PointGraph:
    """Every neighbourhood of a batch, from xyz alone (no gradient), computed once per forward."""

    xyz: torch.Tensor
    neighbours: torch.Tensor
    sampled: dict[int, Sampled]

    @classmethod
    def of(cls, xyz: torch.Tensor, k: int, counts: Sequence[int]) -> PointGraph:
        sampled = {}
        for m in dict.fromkeys(counts):
            index = farthest_point_sample(xyz, m)
            sub = gather(xyz, index)
            sampled[m] = Sampled(index, sub, knn(sub, sub, k), *three_nn(xyz, sub))
        return cls(xyz, knn(xyz, xyz, k), sampled)


class DH3DBackbone(nn.Module):
    """`backbone_local_dilate`: (B, N, in_dim) points → (B, N, local_dim) local features."""

    def __init__(self, cfg: IndoorDH3DConfig) -> None:
        super().__init__()
        self.cfg = cfg
        s1, s2 = cfg.stage1_dim, cfg.stage2_dim
        self.init_conv = ConvPointSet(cfg.in_dim, cfg.init_dim)
        self.init_bn = nn.BatchNorm1d(cfg.init_dim)
        self.stage1 = FlexStack((cfg.init_dim, s1, s1))
        self.stage1_se = SEBlock(s1, cfg.se_reduction)
        self.before_stage2 = UnitConv(s1, s1)
        self.stage2 = FlexStack((s1, s2, s2))
        self.stage2_se = SEBlock(s2, cfg.se_reduction)
        self.stage2_concat = UnitConv(s2 + s1, cfg.local_dim)
        self.shortcut = UnitConv(s1, cfg.local_dim)

    def forward(self, points: torch.Tensor, graph: PointGraph) -> torch.Tensor:
        nb = graph.neighbours
        x = F.relu(point_batch_norm(self.init_bn, self.init_conv(points, nb)))
        x = flex_pool(x, nb)
        x1 = self.stage1_se(self.stage1(x, graph.xyz, nb), nb)
        x2 = self.before_stage2(x1)
        sub = graph.sampled[self.cfg.stage2_points]
        y = self.stage2(gather(x2, sub.index), sub.xyz, sub.neighbours)
        y = interpolate(self.stage2_se(y, sub.neighbours), sub.up_index, sub.up_weight)
        return self.shortcut(x1) + self.stage2_concat(torch.cat([y, x2], dim=2))


class DH3DGlobalHead(nn.Module):
    """`global_before_assemble` + `globalatt_block` + NetVLAD + L2: local features → descriptor."""

    def __init__(self, cfg: IndoorDH3DConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.assemble = FlexStack((cfg.local_dim, cfg.global_dim))
        self.attention = UnitConv(cfg.global_dim, cfg.attention_dim)
        self.attention_out = nn.Linear(cfg.attention_dim, 1)
        self.netvlad = NetVLADLoupe(
            cfg.global_dim,
            cfg.num_clusters,
            cfg.output_dim,
            gating=cfg.gating,
            add_batch_norm=True,
            final_l2=True,
        )

    def point_features(self, local: torch.Tensor, graph: PointGraph):
        """(B, N, global_dim) features and (B, N) attention weights."""
        sub = graph.sampled[self.cfg.global_points]
        y = self.assemble(gather(local, sub.index), sub.xyz, sub.neighbours)
        y = interpolate(y, sub.up_index, sub.up_weight)
        attention = torch.sigmoid(self.attention_out(self.attention(y))).squeeze(2)
        return y, attention

    def forward(self, local: torch.Tensor, graph: PointGraph) -> torch.Tensor:
        y, attention = self.point_features(local, graph)
        # DH3D L2-normalises each point before the assignment (the loupe does not)
        return self.netvlad(F.normalize(y, p=2, dim=2), attention)


class IndoorDH3D(nn.Module):
    """(B, num_points, in_dim) points (xyz zero-meaned, rgb scaled) → (B, output_dim) unit rows."""

    def __init__(self, cfg: IndoorDH3DConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.backbone, self.head = DH3DBackbone(cfg), DH3DGlobalHead(cfg)

    @property
    def dim(self) -> int:
        return self.cfg.output_dim

    def graph(self, points: torch.Tensor) -> PointGraph:
        cfg = self.cfg
        counts = (cfg.stage2_points, cfg.global_points)
        return PointGraph.of(points[..., :3].contiguous(), cfg.neighbours, counts)

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        cfg = self.cfg
        if points.ndim != 3 or points.shape[1:] != (cfg.num_points, cfg.in_dim):
            raise ValueError(
                f"expected points (B, {cfg.num_points}, {cfg.in_dim}), got {tuple(points.shape)}"
            )
        graph = self.graph(points)
        return self.head(self.backbone(points, graph), graph)


def build_indoor_dh3d(cfg: IndoorDH3DConfig, seed: int = 0) -> IndoorDH3D:
    """The network with weights initialised from `seed` (the global RNG is left untouched)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return IndoorDH3D(cfg)
