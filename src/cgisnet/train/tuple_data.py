"""What the training tasks read from a build: the train split's tuples and the val split.

`open_training_data(dataset, cfg)` gives the manifest, the `TupleSampler` of the train split's
tuples (`cfg.tuples`; with `sizes`, the size quota sees each keyframe's point count), the val
split's keyframes and ground truth (`cfg.val_split`; none when the split is missing or has no
database or no queries, with a warning: best.pt is then the last epoch) and the cloud file of
every train and val keyframe. `step_keys` / `step_draws` are the inputs of one training step:
its distinct keyframes and, for training with input variation, the draw of each.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cgisnet.data.tuples import PlaceTuple, TupleSampler
from cgisnet.io.artifacts import GroundTruth
from cgisnet.io.errors import FormatError
from cgisnet.io.manifest import Keyframe, Manifest

log = logging.getLogger(__name__)

TRAIN_SPLIT = "train"


@dataclass
class TrainingData:
    """The parts of a build a training task uses."""

    manifest: Manifest
    sampler: TupleSampler
    """Training tuples of the train split."""
    paths: dict[str, Path]
    """Cloud PLY of every train and val keyframe."""
    val_keyframes: list[Keyframe]
    """The val split's keyframes (empty: no validation)."""
    val_truth: GroundTruth | None
    """The builder's val ground truth (database, queries, true matches)."""
    val_split: str
    """The split `val_keyframes` come from."""

    @property
    def cache_keys(self) -> list[str]:
        """Every key a feature cache must hold: train keyframes, then val keyframes."""
        return list(dict.fromkeys([*self.sampler.keys, *(kf.id for kf in self.val_keyframes)]))

    @property
    def train_keyframes(self) -> list[Keyframe]:
        """The keyframes of `sampler.keys`, in that order."""
        by_id = {kf.id: kf for kf in self.manifest.keyframes}
        return [by_id[k] for k in self.sampler.keys]


def open_training_data(
    dataset_dir: str | Path, cfg: Any, train_split: str = TRAIN_SPLIT, sizes: bool = True
) -> TrainingData:
    """The train tuples and the val split of a build; `cfg` has `tuples` (a `TupleConfig`) and
    `val_split`. A tuple naming a keyframe the manifest does not list is a FormatError."""
    manifest = Manifest.read(dataset_dir)
    num_points = {kf.id: kf.num_points for kf in manifest.keyframes} if sizes else None
    tuples = manifest.tuples(train_split)
    sampler = TupleSampler(tuples, cfg.tuples, num_points)
    val, truth = validation_split(manifest, cfg.val_split)
    paths = {
        kf.id: manifest.cloud_path(kf)
        for kf in manifest.keyframes
        if kf.split in (train_split, cfg.val_split)
    }
    missing = [k for k in sampler.keys if k not in paths]
    if missing:
        raise FormatError(
            tuples.path, "scans", "keyframes listed in manifest.json", f"{missing[:3]}"
        )
    return TrainingData(manifest, sampler, paths, val, truth, cfg.val_split)


def validation_split(manifest: Manifest, split: str) -> tuple[list[Keyframe], GroundTruth | None]:
    """The keyframes and ground truth of `split`, or ([], None) with a warning when it is
    missing or cannot be evaluated (no database, or no queries)."""
    val = manifest.split_keyframes(split)
    if not val:
        log.warning("no %r split in %s: no validation, best.pt = last epoch", split, manifest.root)
        return [], None
    truth = manifest.ground_truth(split)
    if not truth.database or len(truth.database) == len(val):
        log.warning("val split %r has no database or no queries: no validation", split)
        return [], None
    return val, truth


def step_keys(sampler: TupleSampler, group: Sequence[PlaceTuple]) -> list[str]:
    """The distinct keys of a step's tuples, in order of first appearance."""
    return list(dict.fromkeys(sampler.keys[i] for t in group for i in t.members()))


def step_draws(
    keys: Sequence[str], seed: int, epoch: int, step: int, variants: int | None
) -> list[int]:
    """The training draw of each key of a step: one of `variants` cached draws, or (None) a fresh
    draw from a practically endless range; a pure function of (seed, epoch, step)."""
    rng = np.random.default_rng([seed, epoch, step, 1])
    return rng.integers(variants if variants is not None else 2**62, size=len(keys)).tolist()
