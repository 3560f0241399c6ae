"""CGiS-Net = the frozen semantic encoder (from stage 1) + the place head (docs/paper.md C).

`CGiSNet(encoder, head)` is a plain network: `forward(batch) -> (B, 256)` unit descriptors. The
encoder is frozen and kept in eval mode (BatchNorm uses its running statistics, docs/paper.md G.9) unless
`train_encoder` (the "w/o semantics" variant, whose encoder is trained by the place loss).
`encode(batch)` gives the level taps and `head(taps, lengths)` aggregates them — which is what
lets stage 2 cache the taps. Turning clouds into descriptors is `methods.cgisnet.describer`'s job.
"""

from __future__ import annotations

import torch
from torch import nn

from cgisnet.data.batch import KPConvBatch
from cgisnet.methods.cgisnet.place_head import PlaceHead, PlaceHeadConfig
from cgisnet.models.config import KPConvConfig
from cgisnet.models.encoder import KPEncoder
from cgisnet.models.segmentation import KPFCNN


def make_encoder(cfg: KPConvConfig) -> KPEncoder:
    """A KP-FCNN encoder initialised exactly as `KPFCNN(cfg).encoder` (same seeded RNG)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(cfg.seed)
        return KPEncoder(cfg)


def make_head(cfg: PlaceHeadConfig, seed: int) -> PlaceHead:
    """A place head initialised from `seed` (the global RNG is left untouched)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return PlaceHead(cfg)


class CGiSNet(nn.Module):
    """Encoder (frozen unless `train_encoder`) + place head."""

    def __init__(
        self, encoder: KPEncoder | KPFCNN, head: PlaceHead, train_encoder: bool = False
    ) -> None:
        super().__init__()
        self.encoder = encoder.encoder if isinstance(encoder, KPFCNN) else encoder
        self.head = head
        self.train_encoder = train_encoder
        for lvl in head.cfg.levels:
            if not 0 <= lvl < len(self.encoder.level_dims):
                raise ValueError(
                    f"head level {lvl} does not exist (the encoder has "
                    f"{len(self.encoder.level_dims)} levels)"
                )
            if head.cfg.level_dims[lvl] != self.encoder.level_dims[lvl]:
                raise ValueError(
                    f"head expects {head.cfg.level_dims[lvl]} channels at level {lvl}, "
                    f"the encoder gives {self.encoder.level_dims[lvl]}"
                )
        if not train_encoder:
            self.encoder.requires_grad_(False)
            self.encoder.eval()

    @property
    def kpconv_cfg(self) -> KPConvConfig:
        return self.encoder.cfg

    @property
    def dim(self) -> int:
        return self.head.cfg.out_dim

    def train(self, mode: bool = True) -> CGiSNet:
        super().train(mode)
        if not self.train_encoder:
            self.encoder.eval()  # frozen: BatchNorm keeps its stage-1 running statistics
        return self

    def encode(self, batch: KPConvBatch) -> tuple[torch.Tensor, ...]:
        """The encoder's level taps; no autograd graph unless the encoder is trained."""
        with torch.set_grad_enabled(self.train_encoder and torch.is_grad_enabled()):
            return self.encoder(batch)

    def forward(self, batch: KPConvBatch) -> torch.Tensor:
        return self.head(self.encode(batch), batch.lengths)
