"""CGiS-Net's per-point features: what the network that made a descriptor says of every point,
for the correspondences of re-ranking (no second network).

One encoder pass gives the descriptor (the place head over the level taps F0…F4) and, from the
same taps, a feature for every level-0 point: each level's tap carried down to level 0 by the
pyramid's nearest upsampling (the U-Net decoder's own skip-and-upsample path, without its
weights, which the stage-2 checkpoint does not hold), each level scaled to unit norm, the levels
concatenated. Points are the network's level-0 input (the stored cloud's frame: re-gridded and
capped, never rotated at evaluation).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from cgisnet.data.batch import KPConvBatch
from cgisnet.io.cloud import Cloud
from cgisnet.models.inference import eval_mode

POINT_FEATURE_LEVELS = (0, 1, 2, 3)
"""Encoder levels whose taps make a point's feature (those the encoder has)."""


def level_zero_features(
    taps: Sequence[torch.Tensor], batch: KPConvBatch, levels: Sequence[int] = POINT_FEATURE_LEVELS
) -> torch.Tensor:
    """(N_0, Σ C_l) per-point features: the taps of `levels` at each level-0 point's nearest
    point of that level, each level's block L2-normalised."""
    n0 = batch.points[0].shape[0]
    index = torch.arange(n0)
    blocks = []
    for level in range(len(taps)):
        if level > 0:
            up = batch.upsamples[level - 1][:, 0]  # nearest point of `level` for each of level-1
            size = batch.points[level].shape[0]
            index = torch.clamp(up[index], max=size - 1)  # a shadow index: the last point
        if level in levels:
            block = taps[level][index]
            blocks.append(torch.nn.functional.normalize(block, dim=1))
    return torch.cat(blocks, dim=1)


@torch.no_grad()
def describe_points(
    describer, clouds: Sequence[Cloud], keys: Sequence[str | None] | None = None
) -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]]]:
    """(descriptors (B, dim) float32, per cloud (points (n, 3) float64, features (n, F)
    float32)) of a `PlaceDescriber` from one encoder pass per batch."""
    keys = [None] * len(clouds) if keys is None else list(keys)
    net = describer.net
    device = next(net.head.parameters()).device
    descriptors, points = [], []
    with eval_mode(net):
        for start in range(0, len(clouds), describer.batch_size):
            part = slice(start, start + describer.batch_size)
            batch = describer.batch(clouds[part], keys[part]).to(device)
            taps = net.encode(batch)
            descriptors.append(net.head(taps, batch.lengths).float().cpu().numpy())
            feats = level_zero_features(taps, batch).float().cpu().numpy()
            xyz = batch.points[0].double().cpu().numpy()
            ends = np.cumsum(batch.lengths[0].cpu().numpy())
            for lo, hi in zip(np.concatenate([[0], ends[:-1]]), ends, strict=True):
                points.append((xyz[lo:hi], feats[lo:hi]))
    if not descriptors:
        return np.zeros((0, describer.dim), np.float32), []
    return np.ascontiguousarray(np.concatenate(descriptors), np.float32), points
