"""Keyframe clouds of one split as torch Datasets: the stage-1 training samples and the stage-2
network inputs, both made by the one input pipeline (`data.inputs`) in DataLoader workers.

- `SegmentationClouds` (stage 1): item i = the i-th cloud's `Sample` (a keyframe's or another
  stored candidate frame's) with features, labels and a random point cap. Randomness is a pure function of (seed, epoch, index): `set_epoch` before
  iterating (as a DistributedSampler), so a resumed run and any number of workers draw exactly the
  same samples; each sample carries the seed of its pooling-grid rotation for `batch.Collate`.
- `PlaceInputs` (stage 2): item i = the deterministic network input of the i-th key.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from cgisnet.data.inputs import InputPipeline, Sample, regrid, sample_of
from cgisnet.io.artifacts import SegmentationCloud
from cgisnet.io.cloud import read_cloud_ply
from cgisnet.io.errors import MissingInputError
from cgisnet.io.labels import benchmark_index
from cgisnet.io.manifest import Keyframe, Manifest


def read_keyframe_cloud(manifest: Manifest, entry: Keyframe | SegmentationCloud):
    """The stored cloud of a keyframe (or another stored frame); a missing file names it."""
    path = manifest.cloud_path(entry)
    if not path.is_file():
        raise MissingInputError(f"cloud of keyframe {entry.id} missing: {path}")
    return read_cloud_ply(path)


def stage1_clouds(manifest: Manifest, split: str, frames: bool) -> list:
    """What stage 1 reads of a split: every stored candidate frame (`frames`, when the build
    stored them) or the keyframes only."""
    stored = manifest.segmentation_clouds(split) if frames else None
    return stored if stored is not None else manifest.split_keyframes(split)


def first_labelled_cloud(
    manifest: Manifest, entries: Sequence[Keyframe | SegmentationCloud]
) -> int | None:
    """The index of the first stored cloud holding a point with a training label (a ScanNet-20
    class), None when no cloud does. Clouds are read in order until one does: one read on a
    labelled build, every cloud only when the answer is None."""
    for i, entry in enumerate(entries):
        if (benchmark_index(read_keyframe_cloud(manifest, entry).label) >= 0).any():
            return i
    return None


class SegmentationClouds(torch.utils.data.Dataset):
    """Stored clouds (keyframes or `SegmentationCloud`s, in the given order) as stage-1 samples."""

    def __init__(
        self,
        manifest: Manifest,
        keyframes: Sequence[Keyframe | SegmentationCloud],
        pipeline: InputPipeline,
    ) -> None:
        self.manifest = manifest
        self.keyframes = list(keyframes)
        self.pipeline = pipeline
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.keyframes)

    def set_epoch(self, epoch: int) -> None:
        """Select the epoch whose random draws `__getitem__` makes (call before iterating)."""
        self.epoch = int(epoch)

    def with_pipeline(self, pipeline: InputPipeline) -> SegmentationClouds:
        """A shallow copy using another pipeline (e.g. after calibrating the point cap)."""
        other = copy.copy(self)
        other.pipeline = pipeline
        return other

    def stored_sizes(self) -> np.ndarray:
        """Points per stored cloud, from the manifest (before any transform)."""
        return np.array([kf.num_points for kf in self.keyframes], np.int64)

    def __getitem__(self, index: int) -> Sample:
        kf = self.keyframes[index]
        cloud = read_keyframe_cloud(self.manifest, kf)
        rng = np.random.default_rng([self.pipeline.config.seed, self.epoch, int(index)])
        return self.pipeline.segmentation_input(cloud, rng, str(self.manifest.cloud_path(kf)))


class XyzOnly(torch.utils.data.Dataset):
    """A view returning only the coordinates (for `calibrate_neighbor_limits` in workers)."""

    def __init__(self, dataset: torch.utils.data.Dataset) -> None:
        self.dataset = dataset

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, index: int) -> np.ndarray:
        return self.dataset[index].xyz


class _RegriddedSize(torch.utils.data.Dataset):
    def __init__(self, clouds: SegmentationClouds) -> None:
        self.clouds = clouds

    def __len__(self) -> int:
        return len(self.clouds)

    def __getitem__(self, index: int) -> int:
        cloud = read_keyframe_cloud(self.clouds.manifest, self.clouds.keyframes[index])
        return len(regrid(sample_of(cloud), self.clouds.pipeline.grid_m).xyz)


def sizes_after_regrid(clouds: SegmentationClouds, num_workers: int = 0) -> np.ndarray:
    """Points per cloud after the (deterministic) re-grid, before any point cap."""
    if not clouds.pipeline.regrids:
        return clouds.stored_sizes()
    loader = torch.utils.data.DataLoader(
        _RegriddedSize(clouds), batch_size=None, num_workers=num_workers
    )
    return np.fromiter((int(n) for n in loader), np.int64, count=len(clouds))


def variant_key(key: str, draw: int | None) -> str:
    """The name of draw `draw` of a keyframe's training input (the keyframe's own key for the
    deterministic evaluation input)."""
    return key if draw is None else f"{key}@{int(draw)}"


class PlaceInputs(torch.utils.data.Dataset):
    """The stage-2 network input (`InputPipeline.place_input`) of each (key, cloud path, draw):
    draw None = the deterministic evaluation input, an int = that training draw."""

    def __init__(
        self, items: Sequence[tuple[str, Path, int | None]], pipeline: InputPipeline
    ) -> None:
        self.items, self.pipeline = list(items), pipeline

    def __len__(self) -> int:
        return len(self.items)

    @property
    def keys(self) -> list[str]:
        """The name of each item's input (`variant_key`)."""
        return [variant_key(key, draw) for key, _, draw in self.items]

    def __getitem__(self, i: int) -> Sample:
        key, path, draw = self.items[i]
        return self.pipeline.place_input(read_cloud_ply(path), key, draw)
