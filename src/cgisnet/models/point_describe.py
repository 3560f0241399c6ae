"""The describe loop of the point baselines: clouds → fixed-size point arrays → network → rows.

PointNetVLAD, MinkLoc3D and Indoor DH3D each bring a cloud to their own fixed input (`prepare`:
point count, normalisation, channels; seeded by the key) and then run the same loop: batches of
`batch_size` in eval mode (BatchNorm's running statistics, so a descriptor depends on neither its
batch-mates nor, the preparation being canonical, its cloud's point order), the network's rows
optionally L2-normalised (for nets without a final L2), the training flag restored.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from cgisnet.io.cloud import Cloud

Prepare = Callable[[Cloud, "str | None"], np.ndarray]
"""(cloud, key) → (N, C) float32 network input of one cloud."""


@torch.no_grad()
def describe_point_clouds(
    net: nn.Module,
    clouds: Sequence[Cloud],
    keys: Sequence[str] | None,
    prepare: Prepare,
    dim: int,
    batch_size: int = 8,
    l2_normalise: bool = True,
) -> np.ndarray:
    """(B, dim) float32 descriptors of `clouds` (see the module docstring)."""
    keys = [None] * len(clouds) if keys is None else list(keys)
    if len(keys) != len(clouds):
        raise ValueError(f"{len(clouds)} clouds but {len(keys)} keys")
    was_training = net.training
    net.eval()
    device = next(net.parameters()).device
    out = []
    try:
        for start in range(0, len(clouds), batch_size):
            part = zip(clouds[start : start + batch_size], keys[start : start + batch_size],
                       strict=True)  # fmt: skip
            x = np.stack([prepare(cloud, key) for cloud, key in part])
            desc = net(torch.from_numpy(x).to(device))
            if l2_normalise:
                desc = F.normalize(desc, p=2, dim=1)
            out.append(desc.float().cpu().numpy())
    finally:
        net.train(was_training)
    if not out:
        return np.zeros((0, dim), np.float32)
    return np.ascontiguousarray(np.concatenate(out), dtype=np.float32)
