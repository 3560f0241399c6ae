"""The one describer of cached keyframes: a network's trained part over features cached by key.

Training tasks that cache what a frozen part of their network computes (CGiS-Net's encoder taps,
NetVLAD's conv5 maps) validate with `CachedDescriber`: it reads only the keys (`reads = "keys"`)
and runs `head(keys, device)` with the network in eval mode and without gradients, so validation
in the middle of training neither updates BatchNorm nor leaves the network in eval mode.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch
from torch import nn

from cgisnet.models.inference import eval_mode


class CachedDescriber:
    """Keyframes → descriptors from a cache: `head(keys, device)` of `net`, one call per batch."""

    reads = "keys"

    def __init__(
        self,
        net: nn.Module,
        head: Callable[[list[str], torch.device], torch.Tensor],
        name: str,
        dim: int,
        cache_folder: Path,
    ) -> None:
        self.net, self.head, self.name, self.dim = net, head, name, dim
        self.cache_folder = cache_folder

    @torch.no_grad()
    def describe(self, clouds: Sequence, keys: Sequence[str] | None = None) -> np.ndarray:
        if keys is None:
            raise ValueError(f"{self.name}: a cached describer needs the keyframes' keys")
        device = next(self.net.parameters()).device
        with eval_mode(self.net):
            return self.head(list(keys), device).float().cpu().numpy()

    def config(self) -> dict:
        return {"method": self.name, "cache": str(self.cache_folder)}
