"""MinkLoc3D v1's network (`MinkFPN_GeM`, [ML1]) on spconv (docs/paper.md K4.2, K4.5).

    (B, N, 3) points ─ quantise (floor(xyz / q), one voxel per occupied cell, feature 1)
      ─ conv0 k5 ─ BN ─ ReLU                                      stride 1, planes[0]
      ─ per level l = 1..L: conv k2 s2 ─ BN ─ ReLU ─ BasicBlock × layers[l]   stride 2^l
      ─ top-down: 1×1 (planes[-1] → F) on level L, then num_top_down × [transposed k2 s2 back
        to the finer level's voxels + 1×1 (that level → F)]
      ─ GeM over each cloud's voxels ─ (B, F), not normalised

MinkowskiEngine → spconv (the exactness of each is tested against dense `F.conv3d`):
- a stride-1 convolution keeps its input's voxels: `SubMConv3d` with one `indice_key` per
  (voxel set, kernel size), since a key caches the neighbour pairs of one kernel size;
- the stride-2 k2 convolution: `SparseConv3d(k=2, s=2)`, output = the occupied 2×2×2 cells;
- the transposed k2 s2 convolution back to an existing level: `SparseInverseConv3d` with that
  level's down key, which restores exactly its voxels and their order;
- 1×1 convolutions: `nn.Linear` (no bias, as ME) on the voxel features; BatchNorm: `BatchNorm1d`
  over every voxel of the batch, as ME's.

Quantisation (`quantise_batch`): per cloud, c = floor(xyz / q) in float64 (ME's
`sparse_quantize` floors), duplicates dropped, then shifted by the cloud's minimum rounded down
to a multiple of 2^L, so that every index is ≥ 0 (spconv's need) *and* the stride-2^l cells are
ME's cells of the absolute coordinates; the spatial shape is the batch's largest index + 1,
padded up to a multiple of 2^L. Voxels are sorted (batch, i, j, k), so nothing depends on the
order of the points. Init as [ML1]: N(0, 2 / (out · k³)) for every kernel (ME's fan-out), BN
weight 1 and bias 0, GeM p = `gem_p_init`.
"""

from __future__ import annotations

import math
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from cgisnet.methods.minkloc3d.spconv_cpu import import_spconv

GEM_EPS = 1e-6
"""GeM's clamp before the power ([ML1] `layers/pooling.py`)."""


def quantise_batch(
    points: torch.Tensor, quantization_m: float, align: int = 8
) -> tuple[torch.Tensor, list[int]]:
    """((V, 4) int32 contiguous voxel indices [b, i, j, k] sorted, spatial shape [S, S, S]) of
    (B, N, 3) points: see the module docstring (`align` = 2^L)."""
    b, n, _ = points.shape
    cells = torch.floor(points.detach().double() / quantization_m).long()
    low = cells.amin(dim=1, keepdim=True)
    cells = cells - torch.div(low, align, rounding_mode="floor") * align
    size = int(cells.amax()) + 1 if cells.numel() else 1
    size = max(align, -(-size // align) * align)
    batch = torch.arange(b, device=points.device).repeat_interleave(n)
    flat = cells.reshape(-1, 3)
    code = ((batch * size + flat[:, 0]) * size + flat[:, 1]) * size + flat[:, 2]
    code = torch.unique(code)  # sorted: (batch, i, j, k) lexicographic
    k = code % size
    j = torch.div(code, size, rounding_mode="floor") % size
    i = torch.div(code, size * size, rounding_mode="floor") % size
    bi = torch.div(code, size**3, rounding_mode="floor")
    return torch.stack([bi, i, j, k], dim=1).to(torch.int32).contiguous(), [size] * 3


def gem_pool(features: torch.Tensor, batch: torch.Tensor, num_clouds: int, p: torch.Tensor):
    """(num_clouds, C): (mean over a cloud's voxels of clamp(x, eps)^p)^(1/p)."""
    x = features.clamp(min=GEM_EPS).pow(p)
    sums = torch.zeros(num_clouds, x.shape[1], dtype=x.dtype, device=x.device)
    sums = sums.index_add(0, batch, x)
    counts = torch.bincount(batch, minlength=num_clouds).clamp(min=1).to(x.dtype)
    return (sums / counts[:, None]).pow(1.0 / p)


class GeM(nn.Module):
    """Generalised-mean pooling over each cloud's voxels, learnable p."""

    def __init__(self, p: float = 3.0) -> None:
        super().__init__()
        self.p = nn.Parameter(torch.full((1,), float(p)))

    def forward(self, features: torch.Tensor, batch: torch.Tensor, num_clouds: int):
        return gem_pool(features, batch, num_clouds, self.p)


def init_kernel(weight: torch.Tensor, out_channels: int, kernel_volume: int) -> None:
    """Kaiming normal, fan-out, ReLU gain, as ME computes it: std = √(2 / (out · k³))."""
    with torch.no_grad():
        weight.normal_(0.0, math.sqrt(2.0 / (out_channels * kernel_volume)))


def _linear(cin: int, cout: int) -> nn.Linear:
    """A 1×1 convolution: per-voxel linear map without bias."""
    layer = nn.Linear(cin, cout, bias=False)
    init_kernel(layer.weight, cout, 1)
    return layer


def _subm(sp, cin: int, cout: int, k: int, key: str):
    conv = sp.SubMConv3d(cin, cout, k, bias=False, indice_key=key)
    init_kernel(conv.weight, cout, k**3)
    return conv


def _relu_bn(bn: nn.BatchNorm1d, x):
    return x.replace_feature(F.relu(bn(x.features)))


class BasicBlock(nn.Module):
    """ME's BasicBlock at stride 1: conv3 ─ BN ─ ReLU ─ conv3 ─ BN, + shortcut (1×1 + BN when
    the width changes), ReLU. `key` names the voxel set's k3 neighbour pairs."""

    def __init__(self, sp, cin: int, cout: int, key: str) -> None:
        super().__init__()
        self.conv1, self.bn1 = _subm(sp, cin, cout, 3, key), nn.BatchNorm1d(cout)
        self.conv2, self.bn2 = _subm(sp, cout, cout, 3, key), nn.BatchNorm1d(cout)
        self.shortcut = (
            None if cin == cout else nn.Sequential(_linear(cin, cout), nn.BatchNorm1d(cout))
        )

    def forward(self, x):
        out = _relu_bn(self.bn1, self.conv1(x))
        out = self.conv2(out)
        residual = x.features if self.shortcut is None else self.shortcut(x.features)
        return out.replace_feature(F.relu(self.bn2(out.features) + residual))


class MinkFPNGeM(nn.Module):
    """(B, N, 3) float points → (B, feature_size) descriptors (not normalised, as [ML1]).

    `cfg` is a `methods.minkloc3d.describer.MinkLoc3DConfig`."""

    def __init__(self, cfg: Any) -> None:
        super().__init__()
        sp = import_spconv()  # not kept as an attribute: a module cannot be deep-copied
        self.cfg = cfg
        levels = len(cfg.planes)
        self.align = 2**levels
        c0 = cfg.planes[0]
        self.conv0 = _subm(sp, 1, c0, cfg.conv0_kernel, f"subm0_k{cfg.conv0_kernel}")
        self.bn0 = nn.BatchNorm1d(c0)
        self.downs, self.down_bns, self.blocks = nn.ModuleList(), nn.ModuleList(), nn.ModuleList()
        width = c0
        for level, (plane, count) in enumerate(zip(cfg.planes, cfg.layers, strict=True), 1):
            down = sp.SparseConv3d(width, width, 2, 2, bias=False, indice_key=f"down{level}")
            init_kernel(down.weight, width, 8)
            self.downs.append(down)
            self.down_bns.append(nn.BatchNorm1d(width))
            blocks = []
            for _ in range(count):
                blocks.append(BasicBlock(sp, width, plane, f"subm{level}_k3"))
                width = plane
            self.blocks.append(nn.ModuleList(blocks))
        # widths of the feature maps: stride 1 (conv0), then each level's
        widths = [c0, *cfg.planes]
        f = cfg.feature_size
        self.laterals = nn.ModuleList(
            _linear(widths[levels - i], f) for i in range(cfg.num_top_down + 1)
        )
        self.tconvs = nn.ModuleList()
        for i in range(cfg.num_top_down):
            tconv = sp.SparseInverseConv3d(f, f, 2, indice_key=f"down{levels - i}", bias=False)
            init_kernel(tconv.weight, f, 8)
            self.tconvs.append(tconv)
        self.gem = GeM(cfg.gem_p_init)

    def sparse_input(self, points: torch.Tensor):
        """The quantised batch as a `SparseConvTensor` with the constant feature 1."""
        indices, shape = quantise_batch(points, self.cfg.quantization_m, self.align)
        ones = torch.ones(len(indices), 1, dtype=points.dtype, device=points.device)
        tensor = import_spconv().SparseConvTensor
        return tensor(ones, indices.to(points.device), shape, points.shape[0])

    def feature_map(self, points: torch.Tensor):
        """The top-down output: a sparse tensor of `feature_size` features at stride
        2^(L − num_top_down)."""
        x = _relu_bn(self.bn0, self.conv0(self.sparse_input(points)))
        maps = [x]
        for down, bn, blocks in zip(self.downs, self.down_bns, self.blocks, strict=True):
            x = _relu_bn(bn, down(x))
            for block in blocks:
                x = block(x)
            maps.append(x)
        y = x.replace_feature(self.laterals[0](x.features))
        for i, tconv in enumerate(self.tconvs):
            y = tconv(y)
            finer = maps[-2 - i]
            if not torch.equal(y.indices, finer.indices):  # SparseInverseConv3d's contract
                raise RuntimeError("inverse convolution did not restore the finer voxels")
            y = y.replace_feature(y.features + self.laterals[i + 1](finer.features))
        return y

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        if points.ndim != 3 or points.shape[-1] != 3:
            raise ValueError(f"expected (B, N, 3) points, got {tuple(points.shape)}")
        y = self.feature_map(points)
        return self.gem(y.features, y.indices[:, 0].long(), points.shape[0])
