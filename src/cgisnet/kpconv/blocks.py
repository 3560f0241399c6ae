"""KPConv network blocks (docs/paper.md A.3): unary, simple, resnet bottleneck (rigid / deformable /
strided), nearest upsampling, and the pooling helpers.

Every block takes `(x, batch)` where `batch` is a `cgisnet.data.batch.KPConvBatch` (anything with
per-level `points`, `neighbors`, `pools`, `upsamples`). Strided blocks use query points of level
l+1, support points of level l and `pools[l]`.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from cgisnet.kpconv.operator import KPConv
from cgisnet.kpconv.pooling import closest_pool, max_pool

LEAKY_SLOPE = 0.1


class BatchNormBlock(nn.Module):
    """BatchNorm1d over all stacked points (momentum 0.02), or a zero-initialised bias without BN.

    A level can hold a single point; BatchNorm cannot take batch statistics of one value, so in
    training mode such a call normalises with the running statistics and leaves them untouched.
    """

    def __init__(self, channels: int, use_batch_norm: bool, momentum: float) -> None:
        super().__init__()
        self.use_batch_norm = use_batch_norm
        if use_batch_norm:
            self.batch_norm = nn.BatchNorm1d(channels, momentum=momentum)
        else:
            self.bias = nn.Parameter(torch.zeros(channels))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.use_batch_norm:
            return x + self.bias
        bn = self.batch_norm
        if self.training and x.shape[0] < 2:
            return F.batch_norm(
                x, bn.running_mean, bn.running_var, bn.weight, bn.bias, False, 0.0, bn.eps
            )
        return bn(x)


class UnaryBlock(nn.Module):
    """Linear (no bias) → BatchNorm (or bias) → LeakyReLU(0.1) unless `no_relu`."""

    def __init__(
        self,
        in_dim: int,
        out_dim: int,
        use_batch_norm: bool,
        bn_momentum: float,
        no_relu: bool = False,
    ) -> None:
        super().__init__()
        self.mlp = nn.Linear(in_dim, out_dim, bias=False)
        self.batch_norm = BatchNormBlock(out_dim, use_batch_norm, bn_momentum)
        self.no_relu = no_relu

    def forward(self, x: torch.Tensor, batch: object = None) -> torch.Tensor:
        x = self.batch_norm(self.mlp(x))
        return x if self.no_relu else F.leaky_relu(x, LEAKY_SLOPE)


def _conv_geometry(batch, level: int, strided: bool):
    """(query points, support points, neighbour matrix) of a block at `level`."""
    if strided:
        return batch.points[level + 1], batch.points[level], batch.pools[level]
    return batch.points[level], batch.points[level], batch.neighbors[level]


class SimpleBlock(nn.Module):
    """KPConv(in → out/2) → BatchNorm → LeakyReLU."""

    def __init__(
        self,
        in_dim: int,
        out_dim: int,
        radius_m: float,
        sigma_m: float,
        level: int,
        *,
        deformable: bool = False,
        strided: bool = False,
        num_kernel_points: int = 15,
        use_batch_norm: bool = True,
        bn_momentum: float = 0.02,
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        self.level, self.strided = level, strided
        self.kpconv = KPConv(
            in_dim, out_dim // 2, radius_m, sigma_m, num_kernel_points, deformable, generator
        )
        self.batch_norm = BatchNormBlock(out_dim // 2, use_batch_norm, bn_momentum)

    def forward(self, x: torch.Tensor, batch) -> torch.Tensor:
        q, s, nb = _conv_geometry(batch, self.level, self.strided)
        return F.leaky_relu(self.batch_norm(self.kpconv(q, s, nb, x)), LEAKY_SLOPE)


class ResnetBottleneckBlock(nn.Module):
    """unary in→out/4 → KPConv(out/4 → out/4) → BN → LeakyReLU → unary out/4→out (no ReLU),
    plus a shortcut (max-pooled input if strided, unary in→out if in ≠ out); LeakyReLU(sum).

    `pool_shadow_as_zero` selects the official max pool that reads shadow slots as zeros
    (batch-dependent, see `cgisnet.kpconv.pooling`)."""

    def __init__(
        self,
        in_dim: int,
        out_dim: int,
        radius_m: float,
        sigma_m: float,
        level: int,
        *,
        deformable: bool = False,
        strided: bool = False,
        num_kernel_points: int = 15,
        use_batch_norm: bool = True,
        bn_momentum: float = 0.02,
        generator: torch.Generator | None = None,
        pool_shadow_as_zero: bool = False,
    ) -> None:
        super().__init__()
        self.level, self.strided = level, strided
        self.pool_shadow_as_zero = pool_shadow_as_zero
        mid = out_dim // 4
        if in_dim != mid:
            self.unary1: nn.Module = UnaryBlock(in_dim, mid, use_batch_norm, bn_momentum)
        else:
            self.unary1 = nn.Identity()
        self.kpconv = KPConv(mid, mid, radius_m, sigma_m, num_kernel_points, deformable, generator)
        self.batch_norm_conv = BatchNormBlock(mid, use_batch_norm, bn_momentum)
        self.unary2 = UnaryBlock(mid, out_dim, use_batch_norm, bn_momentum, no_relu=True)
        if in_dim != out_dim:
            self.unary_shortcut: nn.Module = UnaryBlock(
                in_dim, out_dim, use_batch_norm, bn_momentum, no_relu=True
            )
        else:
            self.unary_shortcut = nn.Identity()

    def forward(self, features: torch.Tensor, batch) -> torch.Tensor:
        q, s, nb = _conv_geometry(batch, self.level, self.strided)
        x = self.unary1(features)
        x = F.leaky_relu(self.batch_norm_conv(self.kpconv(q, s, nb, x)), LEAKY_SLOPE)
        x = self.unary2(x)
        shortcut = max_pool(features, nb, self.pool_shadow_as_zero) if self.strided else features
        return F.leaky_relu(x + self.unary_shortcut(shortcut), LEAKY_SLOPE)


class NearestUpsampleBlock(nn.Module):
    """Features of level `level` → level `level − 1` by copying the closest coarser point's."""

    def __init__(self, level: int) -> None:
        super().__init__()
        self.level = level

    def forward(self, x: torch.Tensor, batch) -> torch.Tensor:
        return closest_pool(x, batch.upsamples[self.level - 1])

    def extra_repr(self) -> str:
        return f"level {self.level} → {self.level - 1}"


def parse_block_name(name: str) -> tuple[str, bool, bool]:
    """'resnetb_deformable_strided' → ('resnetb', deformable=True, strided=True)."""
    if name in ("nearest_upsample", "unary"):
        return name.split("_")[0], False, False
    parts = name.split("_")
    kind, flags = parts[0], parts[1:]
    if kind not in {"simple", "resnetb"} or flags not in (
        [],
        ["deformable"],
        ["strided"],
        ["deformable", "strided"],
    ):
        raise ValueError(f"unknown block name {name!r}")
    return kind, "deformable" in flags, "strided" in flags
