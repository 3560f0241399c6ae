"""NetVLAD's clusters of the place head from k-means of training points (the `kmeans` head init).

With PyTorch's default init every cloud starts at nearly the same descriptor and the head could
not fit its own training split (docs/fitting.md); k-means of the projected points of evenly spaced
training keyframes starts the clusters where the points are.
"""

from __future__ import annotations

import logging

import numpy as np
import torch

from cgisnet.data.batch import Collate
from cgisnet.data.inputs import InputPipeline
from cgisnet.io.cloud import read_cloud_ply
from cgisnet.methods.cgisnet.cached_taps import FeatureCache
from cgisnet.methods.cgisnet.network import CGiSNet
from cgisnet.methods.cgisnet.presets import PlaceConfig
from cgisnet.models.inference import eval_mode
from cgisnet.train.tuple_data import TrainingData

log = logging.getLogger(__name__)


@torch.no_grad()
def init_clusters(
    net: CGiSNet,
    pipeline: InputPipeline,
    data: TrainingData,
    cache: FeatureCache | None,
    cfg: PlaceConfig,
    device: torch.device,
) -> None:
    """NetVLAD's clusters from k-means of the projected points of evenly spaced training
    keyframes (their evaluation inputs; from the cache when there is one). Deterministic, so
    every DDP rank gets the same head; a resumed run skips it (the checkpoint holds the head).
    Eval mode: a trained encoder's BatchNorm must not update its statistics here."""
    init, keys = cfg.head_init, data.sampler.keys
    picks = np.linspace(0, len(keys) - 1, min(init.sample_clouds, len(keys))).astype(int)
    chosen = [keys[i] for i in dict.fromkeys(picks.tolist())]
    levels = cfg.head.levels
    with eval_mode(net):
        if cache is not None:
            taps = cache.taps(chosen, device)[0]
        else:
            collate = Collate(net.kpconv_cfg.pyramid(random_grid_rotation=False))
            parts: dict[int, list[torch.Tensor]] = {lvl: [] for lvl in levels}
            for i in range(0, len(chosen), cfg.batch_clouds):
                batch = collate(
                    [
                        pipeline.place_input(read_cloud_ply(data.paths[k]), k)
                        for k in chosen[i : i + cfg.batch_clouds]
                    ]
                )
                out = net.encode(batch.to(device))
                for lvl in levels:
                    parts[lvl].append(out[lvl])
            taps = [
                torch.cat(parts[lvl]) if lvl in parts else None for lvl in range(max(levels) + 1)
            ]
        alpha = net.head.init_clusters(taps, init.rows_per_level, cfg.loop.seed)
    log.info("NetVLAD clusters: k-means of %d training clouds (alpha %.3g)", len(chosen), alpha)
