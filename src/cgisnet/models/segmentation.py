"""KP-FCNN for semantic segmentation: encoder, U-Net decoder, per-point head (docs/paper.md A.3, B).

Decoder: each `nearest_upsample` copies the closest coarser point's features to the finer level,
the next block gets the concatenated encoder skip of that level: 1024+512→512, 512+256→256,
256+128→128, 128+64→64 at the paper widths. Head: Unary(64→64, bias, LeakyReLU) then
Unary(64→20, bias) with LeakyReLU on the logits (as [CGiS]; `relu_on_logits=False` for upstream).
"""

from __future__ import annotations

import torch
from torch import nn

from cgisnet.kpconv.blocks import NearestUpsampleBlock, UnaryBlock, parse_block_name
from cgisnet.models.config import KPConvConfig
from cgisnet.models.encoder import KPEncoder


class KPDecoder(nn.Module):
    """`forward(levels, batch) -> (N_0, out_dim)` features from the encoder's per-level outputs."""

    def __init__(self, cfg: KPConvConfig, level_dims: list[int], final_width: int) -> None:
        super().__init__()
        level = len(level_dims) - 1
        in_dim, out_dim = level_dims[-1], final_width
        self.blocks = nn.ModuleList()
        self.concat_level: list[int | None] = []  # skip level concatenated before this block
        previous_upsample = False
        for name in cfg.decoder_blocks:
            kind, _, _ = parse_block_name(name)
            skip = None
            if previous_upsample:
                skip = level
                in_dim += level_dims[level]
            self.concat_level.append(skip)
            if kind == "nearest":
                self.blocks.append(NearestUpsampleBlock(level))
                level, out_dim = level - 1, out_dim // 2
            elif kind == "unary":
                self.blocks.append(
                    UnaryBlock(in_dim, out_dim, cfg.use_batch_norm, cfg.batch_norm_momentum)
                )
                in_dim = out_dim
            else:
                raise ValueError(f"{name!r} is not a decoder block")
            previous_upsample = kind == "nearest"
        if level != 0:
            raise ValueError(f"decoder ends at level {level}, expected 0")
        self.out_dim = in_dim

    def forward(self, levels: tuple[torch.Tensor, ...], batch) -> torch.Tensor:
        x = levels[-1]
        for block, skip in zip(self.blocks, self.concat_level, strict=True):
            if skip is not None:
                x = torch.cat((x, levels[skip]), dim=1)
            x = block(x, batch)
        return x


class KPFCNN(nn.Module):
    """Encoder + decoder + head; `forward(batch) -> logits (N_0, num_classes)`.

    Built under a forked RNG seeded with `cfg.seed`: two models from one config are identical.
    """

    def __init__(self, cfg: KPConvConfig) -> None:
        super().__init__()
        self.cfg = cfg
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(cfg.seed)
            self.encoder = KPEncoder(cfg)
            self.decoder = KPDecoder(cfg, self.encoder.level_dims, self.encoder.final_width)
            self.head_mlp = UnaryBlock(self.decoder.out_dim, cfg.first_features_dim, False, 0.0)
            self.head_softmax = UnaryBlock(
                cfg.first_features_dim, cfg.num_classes, False, 0.0, no_relu=not cfg.relu_on_logits
            )

    def forward(self, batch) -> torch.Tensor:
        return self.head_softmax(self.head_mlp(self.decoder(self.encoder(batch), batch)))

    def encode(self, batch) -> tuple[torch.Tensor, ...]:
        """The encoder's per-level features F1…F5 (docs/paper.md C.1) without running the decoder."""
        return self.encoder(batch)
