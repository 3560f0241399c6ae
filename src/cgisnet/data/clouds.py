"""Keyframe clouds of one split as a torch Dataset, the per-sample transforms, and a seeded collate.

The dataset only LOADS what the builder wrote (docs/data-format.md): xyz (camera frame,
zero-meaned), the input features of SPEC A.6 ([1] or [1, r, g, b] with rgb/255) and the labels as
ScanNet-20 training targets (0…19, -1 = ignored; SPEC B.1). The per-sample transforms are separate
small functions applied in `__getitem__`, i.e. in the DataLoader worker:

- `regrid`: grid subsampling to the network's `first_subsampling_dl_m` when it is coarser than the
  stored grid (the clouds are stored at 4 cm; the small preset runs at 8 cm);
- `random_point_cap`: a uniform random subset without replacement above `max_in_points`
  (SPEC A.7, the only random step of stage-1 sampling besides the pooling-grid rotation).

Randomness is a pure function of (seed, epoch, index): `set_epoch` before iterating (as a
DistributedSampler), so a resumed run and any number of workers draw exactly the same samples.
`SeededCollate` draws the random pooling-grid rotations of a batch from its samples' seeds, so a
batch is a function of its contents too, whichever worker builds it.
"""

from __future__ import annotations

import copy
import logging
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from cgisnet.build import cloud_path, load_manifest, read_cloud_ply
from cgisnet.data.batch import KPConvBatch, collate_clouds
from cgisnet.errors import FormatError
from cgisnet.geometry import grid_subsample
from cgisnet.kpconv.pyramid import PyramidConfig
from cgisnet.scannet.labels import benchmark_index

logger = logging.getLogger(__name__)

STORED_GRID_M = 0.04
"""Grid of the stored clouds when the manifest does not say (the builder's default)."""


@dataclass(frozen=True)
class CloudSample:
    """One keyframe cloud ready for `collate_clouds` (it reads xyz, features, labels)."""

    xyz: np.ndarray
    """(N, 3) float32 metres, camera frame, zero-meaned."""
    features: np.ndarray
    """(N, F) float32: [1] or [1, r, g, b] with colours in [0, 1]."""
    labels: np.ndarray
    """(N,) int64 ScanNet-20 index 0…19, -1 = ignored."""
    index: int
    """Position of the keyframe in its dataset."""
    seed: int = 0
    """Seed for the batch-level randomness (pooling-grid rotation), drawn per (epoch, index)."""


def input_features(rgb: np.ndarray, in_features_dim: int) -> np.ndarray:
    """(N, in_features_dim) float32: [1] or [1, r/255, g/255, b/255] (SPEC A.6)."""
    ones = np.ones((len(rgb), 1), np.float32)
    if in_features_dim == 1:
        return ones
    if in_features_dim == 4:
        return np.concatenate([ones, np.asarray(rgb, np.float32) / 255.0], axis=1)
    raise ValueError(f"in_features_dim must be 1 or 4 (SPEC A.6), got {in_features_dim}")


def regrid(sample: CloudSample, grid_m: float) -> CloudSample:
    """Grid-subsample the cloud at `grid_m` (barycentre, mean features, majority label)."""
    xyz, feats, labels = grid_subsample(sample.xyz, grid_m, sample.features, sample.labels)
    return replace(sample, xyz=xyz, features=feats, labels=labels)


def random_point_cap(sample: CloudSample, max_points: int, rng: np.random.Generator) -> CloudSample:
    """Keep a uniform random subset of `max_points` points (in their stored order) if larger."""
    n = len(sample.xyz)
    if n <= max_points:
        return sample
    keep = np.sort(rng.choice(n, size=max_points, replace=False))
    return replace(
        sample, xyz=sample.xyz[keep], features=sample.features[keep], labels=sample.labels[keep]
    )


@dataclass(frozen=True)
class CloudTransform:
    """The per-sample transforms of stage 1, applied in the DataLoader worker."""

    grid_m: float | None = None
    """Re-grid to this size (metres) when coarser than the stored grid; None = as stored."""
    max_points: int | None = None
    """Random point cap (SPEC A.7 `max_in_points`); None = no cap."""

    def __call__(self, sample: CloudSample, rng: np.random.Generator) -> CloudSample:
        if self.grid_m is not None:
            sample = regrid(sample, self.grid_m)
        if self.max_points is not None:
            sample = random_point_cap(sample, self.max_points, rng)
        return sample


class KeyframeClouds(torch.utils.data.Dataset):
    """The keyframes of one split of a build (manifest order); item i = `CloudSample`."""

    def __init__(
        self,
        dataset_dir: str | Path,
        split: str,
        in_features_dim: int = 4,
        grid_m: float | None = None,
        max_points: int | None = None,
        seed: int = 0,
    ) -> None:
        self.dataset_dir = Path(dataset_dir)
        manifest = load_manifest(self.dataset_dir)
        self.split = split
        self.keyframes = [kf for kf in manifest["keyframes"] if kf["split"] == split]
        self.stored_grid_m = float(manifest.get("config", {}).get("grid_m") or STORED_GRID_M)
        input_features(np.zeros((0, 3)), in_features_dim)  # validates the dimension early
        self.in_features_dim = in_features_dim
        if grid_m is not None and grid_m < self.stored_grid_m * (1 - 1e-6):
            logger.warning(
                "network grid %.3f m is finer than the stored %.3f m grid; clouds stay as stored",
                grid_m,
                self.stored_grid_m,
            )
        coarser = grid_m is not None and grid_m > self.stored_grid_m * (1 + 1e-6)
        self.transform = CloudTransform(grid_m if coarser else None, max_points)
        self.seed = seed
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.keyframes)

    def set_epoch(self, epoch: int) -> None:
        """Select the epoch whose random draws `__getitem__` makes (call before iterating)."""
        self.epoch = int(epoch)

    def with_transform(self, transform: CloudTransform) -> KeyframeClouds:
        """A shallow copy using another transform (e.g. after calibrating the point cap)."""
        other = copy.copy(self)
        other.transform = transform
        return other

    def stored_sizes(self) -> np.ndarray:
        """Points per stored cloud, from the manifest (before any transform)."""
        return np.array([int(kf["num_points"]) for kf in self.keyframes], np.int64)

    def load(self, index: int) -> CloudSample:
        """The stored cloud of keyframe `index`, untransformed."""
        kf = self.keyframes[index]
        path = cloud_path(self.dataset_dir, kf)
        if not path.is_file():
            raise FileNotFoundError(f"cloud of keyframe {kf['id']} missing: {path}")
        cloud = read_cloud_ply(path)
        if len(cloud.xyz) == 0:
            raise FormatError(path, "element vertex", "at least one point", "0 points")
        return CloudSample(
            xyz=cloud.xyz,
            features=input_features(cloud.rgb, self.in_features_dim),
            labels=benchmark_index(cloud.label),
            index=index,
        )

    def __getitem__(self, index: int) -> CloudSample:
        rng = np.random.default_rng([self.seed, self.epoch, int(index)])
        sample = self.transform(self.load(index), rng)
        return replace(sample, seed=int(rng.integers(2**62)))


class XyzOnly(torch.utils.data.Dataset):
    """A view returning only the coordinates (for `calibrate_neighbor_limits` in workers)."""

    def __init__(self, dataset: torch.utils.data.Dataset) -> None:
        self.dataset = dataset

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, index: int) -> np.ndarray:
        return self.dataset[index].xyz


class SeededCollate:
    """Picklable collate_fn: `collate_clouds` with the pooling-grid rotations drawn from the
    samples' seeds (not from a worker's RNG), so a batch depends only on what it holds."""

    def __init__(self, cfg: PyramidConfig) -> None:
        self.cfg = cfg

    def __call__(self, items: Sequence[CloudSample]) -> KPConvBatch:
        rng = None
        if self.cfg.random_grid_rotation:
            rng = np.random.default_rng([int(s.seed) for s in items])
        return collate_clouds(items, self.cfg, rng)


def sizes_after_transform(dataset: KeyframeClouds, num_workers: int = 0) -> np.ndarray:
    """Points per cloud after the (deterministic) re-grid, before any point cap."""
    if dataset.transform.grid_m is None:
        return dataset.stored_sizes()
    view = dataset.with_transform(CloudTransform(dataset.transform.grid_m, None))
    loader = torch.utils.data.DataLoader(
        XyzOnly(view), batch_size=None, num_workers=num_workers, collate_fn=len
    )
    return np.fromiter(loader, np.int64, count=len(view))
