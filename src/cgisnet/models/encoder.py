"""The KPConv encoder (docs/paper.md A.1–A.3) returning one feature tensor per level (docs/paper.md C.1).

`levels[l]` is the output of the last block of level l before its strided block (for the last
level: the encoder's final output) — the U-Net skips and CGiS-Net's F1…F5 taps at once.

Construction follows the official bookkeeping: block radius r starts at dl₀·conv_radius and doubles
at every strided block, as does the output width; σ = r·kp_extent/conv_radius; after a `simple`
block the next input width is out/2, after any other block it is out.
"""

from __future__ import annotations

import torch
from torch import nn

from cgisnet.kpconv.blocks import ResnetBottleneckBlock, SimpleBlock, parse_block_name
from cgisnet.models.config import KPConvConfig


def make_conv_block(
    name: str, in_dim: int, out_dim: int, radius_m: float, level: int, cfg: KPConvConfig
) -> nn.Module:
    """A `simple*` or `resnetb*` block as named, with this level's geometry."""
    kind, deformable, strided = parse_block_name(name)
    if kind not in ("simple", "resnetb"):
        raise ValueError(f"{name!r} is not an encoder block")
    extra = {"pool_shadow_as_zero": cfg.pool_shadow_as_zero} if kind == "resnetb" else {}
    block = SimpleBlock if kind == "simple" else ResnetBottleneckBlock
    return block(
        in_dim,
        out_dim,
        radius_m,
        radius_m * cfg.kp_extent / cfg.conv_radius,
        level,
        deformable=deformable,
        strided=strided,
        num_kernel_points=cfg.num_kernel_points,
        use_batch_norm=cfg.use_batch_norm,
        bn_momentum=cfg.batch_norm_momentum,
        **extra,
    )


class KPEncoder(nn.Module):
    """Encoder: `forward(batch) -> tuple of per-level features` (N_l, level_dims[l])."""

    def __init__(self, cfg: KPConvConfig) -> None:
        super().__init__()
        self.cfg = cfg
        radius = cfg.first_subsampling_dl_m * cfg.conv_radius
        in_dim, out_dim, level = cfg.in_features_dim, cfg.first_features_dim, 0
        self.blocks = nn.ModuleList()
        self.tap_before: list[bool] = []  # tap the features entering this block (strided)
        self.level_dims: list[int] = []
        for name in cfg.encoder_blocks:
            _, _, strided = parse_block_name(name)
            self.tap_before.append(strided)
            if strided:
                self.level_dims.append(in_dim)
            self.blocks.append(make_conv_block(name, in_dim, out_dim, radius, level, cfg))
            in_dim = out_dim // 2 if name.startswith("simple") else out_dim
            if strided:
                level, radius, out_dim = level + 1, radius * 2.0, out_dim * 2
        self.level_dims.append(in_dim)
        self.out_dim = in_dim
        self.final_width = out_dim  # the official decoder's starting "out_dim"

    def forward(self, batch) -> tuple[torch.Tensor, ...]:
        x = batch.features
        levels = []
        for block, tap in zip(self.blocks, self.tap_before, strict=True):
            if tap:
                levels.append(x)
            x = block(x, batch)
        levels.append(x)
        return tuple(levels)
