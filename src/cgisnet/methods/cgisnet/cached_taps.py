"""The read side of the encoder-tap cache (`feature_cache`), and the cache of a stage-2 run.

`prepare_feature_cache` makes (or finds) the cache of every input a stage-2 run reads — the
evaluation input of each train and val keyframe and, with input variation, the cached training
draws — with every DDP rank computing its share; `FeatureCache.taps(keys)` gives the level
features and lengths the place head takes; `cached_describer` puts the head over the cache behind
the describer contract (validation).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from cgisnet.data.clouds import variant_key
from cgisnet.data.inputs import InputPipeline
from cgisnet.io.errors import FormatError
from cgisnet.io.jsonio import read_json
from cgisnet.methods.cgisnet.feature_cache import (
    CACHE_FORMAT,
    build_feature_cache,
    write_cache_index,
)
from cgisnet.methods.cgisnet.network import CGiSNet
from cgisnet.methods.cgisnet.presets import PlaceConfig
from cgisnet.train.cached import CachedDescriber
from cgisnet.train.runtime import Distributed, barrier
from cgisnet.train.tuple_data import TrainingData

log = logging.getLogger(__name__)


class FeatureCache:
    """Read side: `taps(keys)` gives the level features and lengths the place head takes."""

    def __init__(self, folder: str | Path, num_levels: int) -> None:
        self.folder = Path(folder)
        path = self.folder / "index.json"
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such file (the cache is incomplete)")
        doc = read_json(path, "a feature-cache index")
        if (
            not isinstance(doc, dict)
            or doc.get("format") != CACHE_FORMAT
            or doc.get("fingerprint") != self.folder.name
        ):
            raise FormatError(path, "format/fingerprint", f"{CACHE_FORMAT} of {self.folder.name}")
        self.levels: list[int] = [int(v) for v in doc["levels"]]
        self.dtype = str(doc["dtype"])
        self.num_levels = num_levels
        self._arrays: dict[tuple[str, int], np.ndarray] = {}
        self._where: dict[str, tuple[str, np.ndarray, np.ndarray]] = {}
        for name in doc["chunks"]:
            meta = read_json(self.folder / f"{name}.json", "a feature-cache chunk")
            lengths = np.asarray(meta["lengths"], np.int64).reshape(
                len(meta["keys"]), len(self.levels)
            )
            offsets = np.cumsum(lengths, axis=0) - lengths
            for k, key in enumerate(meta["keys"]):
                self._where[key] = (name, offsets[k], lengths[k])

    def __contains__(self, key: str) -> bool:
        return key in self._where

    def __len__(self) -> int:
        return len(self._where)

    def _array(self, chunk: str, level: int) -> np.ndarray:
        if (chunk, level) not in self._arrays:
            self._arrays[chunk, level] = np.load(
                self.folder / f"{chunk}_level{level}.npy", mmap_mode="r"
            )
        return self._arrays[chunk, level]

    def taps(
        self, keys: Sequence[str], device: torch.device | str = "cpu"
    ) -> tuple[list[torch.Tensor | None], list[torch.Tensor | None]]:
        """Per level (None where not cached): float32 rows of `keys` stacked, and (B,) lengths."""
        missing = [k for k in keys if k not in self._where]
        if missing:
            raise KeyError(
                f"feature cache {self.folder}: {len(missing)} keys missing, e.g. {missing[:3]}"
            )
        feats: list[torch.Tensor | None] = [None] * self.num_levels
        lens: list[torch.Tensor | None] = [None] * self.num_levels
        for j, lvl in enumerate(self.levels):
            parts, counts = [], []
            for key in keys:
                chunk, off, n = self._where[key]
                parts.append(self._array(chunk, lvl)[off[j] : off[j] + n[j]])
                counts.append(int(n[j]))
            feats[lvl] = torch.from_numpy(np.concatenate(parts).astype(np.float32)).to(device)
            lens[lvl] = torch.tensor(counts, dtype=torch.int64, device=device)
        return feats, lens

    def disk_bytes(self) -> int:
        """Bytes of the cache's files."""
        return sum(p.stat().st_size for p in self.folder.iterdir() if p.is_file())


def cached_describer(net: CGiSNet, cache: FeatureCache, name: str) -> CachedDescriber:
    """The place head of `net` over the cached encoder taps of the keyframes it is handed."""
    return CachedDescriber(
        net, lambda keys, device: net.head(*cache.taps(keys, device)), name, net.dim, cache.folder
    )


def prepare_feature_cache(
    root: Path,
    net: CGiSNet,
    pipeline: InputPipeline,
    data: TrainingData,
    cfg: PlaceConfig,
    dist: Distributed,
    progress: bool,
) -> FeatureCache:
    """The cache (under `root`) of every input the stage-2 run `cfg` reads: the evaluation input
    of each train and val keyframe and, with `train_variation`, `cache.variants` training draws of
    each train keyframe; each DDP rank computes its share, rank 0 writes the index."""
    paths, train_keys = data.paths, data.sampler.keys
    items = [(k, paths[k], None) for k in data.cache_keys]  # the evaluation inputs
    if cfg.train_variation:  # and the cached training draws of every train keyframe
        items += [(k, paths[k], d) for d in range(cfg.cache.variants) for k in train_keys]
    levels = sorted(set(cfg.head.levels))
    folder = build_feature_cache(
        root,
        net,
        pipeline,
        items,
        levels,
        data.manifest.dataset_id,
        cfg.cache.dtype,
        cfg.cache.chunk_keyframes,
        cfg.batch_clouds,
        cfg.loop.num_workers,
        dist.rank,
        dist.world_size,
        progress and dist.is_main,
    )
    if dist.enabled:
        barrier(dist)
        if dist.is_main:
            keys = [variant_key(k, d) for k, _, d in items]
            write_cache_index(
                folder, keys, cfg.cache.chunk_keyframes, levels, cfg.cache.dtype, net, pipeline
            )
        barrier(dist)
    cache = FeatureCache(folder, net.kpconv_cfg.num_levels)
    log.info(
        "encoder cache %s: %d inputs, %.2f MB each (%s)",
        folder,
        len(cache),
        cache.disk_bytes() / max(len(cache), 1) / 2**20,
        cfg.cache.dtype,
    )
    return cache
