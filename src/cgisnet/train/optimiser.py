"""The optimiser settings the training tasks share."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class AdamConfig:
    """Adam with a per-epoch decay: CGiS-Net's stage 2 (docs/paper.md C.4) and the NetVLAD image
    baseline trained with the same loss."""

    lr: float = 1e-4
    """Adam learning rate."""
    weight_decay: float = 1e-3
    """Adam weight decay (coupled L2, as torch.optim.Adam; not AdamW)."""
    lr_decay: float = 0.9
    """Learning rate × this after every epoch."""

    def __post_init__(self) -> None:
        if not self.lr > 0:
            raise ValueError(f"lr must be > 0, got {self.lr}")
        if not self.weight_decay >= 0:
            raise ValueError(f"weight_decay must be >= 0, got {self.weight_decay}")
        if not 0 < self.lr_decay <= 1:
            raise ValueError(f"lr_decay must be in (0, 1], got {self.lr_decay}")
