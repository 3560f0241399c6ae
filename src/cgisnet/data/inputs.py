"""The input pipeline: how a stored keyframe cloud becomes a network input, for both stages.

One `InputConfig` (point cap, colour, seed) and small composable transforms of a `Sample`:

- `canonicalise`: points in a canonical order (by x, y, z, then colour), so nothing downstream
  can depend on the order the points came in;
- `regrid`: grid subsampling to the network's level-0 grid when it is coarser than the stored one
  (barycentre, mean colour / features, majority label);
- `cap_points`: a uniform subset of `max_points` points without replacement, drawn from the rng it
  is given: `keyed_rng(key, seed)` makes it a fixed function of the keyframe (evaluation),
  `draw_rng(key, seed, draw)` one of many draws of it (stage-2 training: a fresh subset and a fresh
  pooling-grid orientation at every load, as the official loader, docs/paper.md A.7, C.4), and
  `np.random.default_rng([seed, epoch, index])` the stage-1 draw of an epoch;
- `with_features`: the input features of docs/paper.md A.6, [1] or [1, r, g, b] with colours in [0, 1].

`InputPipeline` binds the config to the grids of a network and a build. The order of the steps is
the stage's: stage 2 canonicalises first and makes features last; stage 1 makes features first
(its mean features are averaged by the re-grid) — both kept as they were when these were two
code paths, so checkpoints of earlier versions are reproduced bit for bit.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, replace

import numpy as np

from cgisnet.geometry.grid import grid_subsample
from cgisnet.io.bounds import MAX_COUNT, check_between, check_seed
from cgisnet.io.cloud import Cloud
from cgisnet.io.errors import InputError
from cgisnet.io.hashing import key_seed
from cgisnet.io.labels import benchmark_index

_GRID_TOLERANCE = 1e-6


@dataclass(frozen=True)
class InputConfig:
    """What reaches the network of a stored cloud (the grid follows the network)."""

    max_points: int | None = 9000
    """Point cap: a cloud with more points keeps a uniform subset of this many (docs/paper.md A.7, C.4);
    None = no cap (stage 1: calibrated as the 80th percentile of the training clouds)."""
    use_colour: bool = True
    """Features [1, r, g, b] (colour in [0, 1]) if True, else [1] (docs/paper.md A.6)."""
    seed: int = 0
    """Mixed with each cloud's key (evaluation) or with (epoch, index) (training) to draw the
    point subset."""

    def __post_init__(self) -> None:
        # A cap of 0 (or less) would hand the network empty clouds, which fails far from here.
        if self.max_points is not None and self.max_points < 1:
            raise ValueError(f"max_points must be >= 1 or null, got {self.max_points}")
        if self.max_points is not None:
            check_between("max_points", self.max_points, 1, MAX_COUNT)
        check_seed("seed", self.seed)

    @property
    def in_features_dim(self) -> int:
        return 4 if self.use_colour else 1


@dataclass(frozen=True)
class Sample:
    """One cloud on its way through the pipeline."""

    xyz: np.ndarray
    """(N, 3) float32 metres, camera frame, zero-meaned."""
    rgb: np.ndarray | None
    """(N, 3) float32 colours in 0…255 until `with_features` turns them into features."""
    features: np.ndarray | None = None
    """(N, F) float32 network input features (after `with_features`)."""
    labels: np.ndarray | None = None
    """(N,) int64 training targets 0…19, -1 = ignored (stage 1), or None."""
    seed: int | None = None
    """Seed of this cloud's random pooling-grid rotation (`batch.Collate`); None = no rotation
    (the deterministic evaluation input)."""

    def take(self, keep: np.ndarray) -> Sample:
        """The sample restricted to the rows `keep`."""
        pick = lambda a: None if a is None else a[keep]  # noqa: E731
        return replace(
            self,
            xyz=self.xyz[keep],
            rgb=pick(self.rgb),
            features=pick(self.features),
            labels=pick(self.labels),
        )


def sample_of(cloud: Cloud, with_labels: bool = False, name: str = "") -> Sample:
    """A pipeline sample of a stored cloud (labels as stage-1 training targets if asked)."""
    if len(cloud.xyz) == 0:
        raise InputError(f"cloud {name}: no points")
    return Sample(
        xyz=np.asarray(cloud.xyz, np.float32),
        rgb=np.asarray(cloud.rgb, np.float32),
        labels=benchmark_index(cloud.label) if with_labels else None,
    )


def canonicalise(sample: Sample) -> Sample:
    """Points sorted by (x, y, z, r, g, b): the input order cannot matter downstream."""
    xyz, rgb = sample.xyz, sample.rgb
    keys = (xyz[:, 2], xyz[:, 1], xyz[:, 0])
    if rgb is not None:
        keys = (rgb[:, 2], rgb[:, 1], rgb[:, 0], *keys)
    return sample.take(np.lexsort(keys))


def regrid(sample: Sample, grid_m: float) -> Sample:
    """Grid-subsample at `grid_m` metres: barycentre, mean colour / features, majority label."""
    values = [a for a in (sample.rgb, sample.features) if a is not None]
    widths = [a.shape[1] for a in values]
    stacked = np.concatenate(values, axis=1) if len(values) > 1 else (values or [None])[0]
    xyz, mean, labels = grid_subsample(sample.xyz, grid_m, stacked, sample.labels)
    parts = np.split(mean, np.cumsum(widths)[:-1], axis=1) if mean is not None else []
    rgb = parts.pop(0) if sample.rgb is not None else None
    features = parts.pop(0) if sample.features is not None else None
    return replace(sample, xyz=xyz, rgb=rgb, features=features, labels=labels)


def cap_points(sample: Sample, max_points: int, rng: np.random.Generator) -> Sample:
    """A uniform subset of `max_points` points (kept in their order) if the cloud is larger;
    `rng` is only drawn from when the cap applies."""
    n = len(sample.xyz)
    if n <= max_points:
        return sample
    return sample.take(np.sort(rng.choice(n, size=max_points, replace=False)))


def input_features(rgb: np.ndarray, in_features_dim: int) -> np.ndarray:
    """(N, in_features_dim) float32: [1] or [1, r/255, g/255, b/255] (docs/paper.md A.6)."""
    ones = np.ones((len(rgb), 1), np.float32)
    if in_features_dim == 1:
        return ones
    if in_features_dim == 4:
        return np.concatenate([ones, np.asarray(rgb, np.float32) / 255.0], axis=1)
    raise ValueError(f"in_features_dim must be 1 or 4 (docs/paper.md A.6), got {in_features_dim}")


def with_features(sample: Sample, in_features_dim: int) -> Sample:
    """The colours replaced by the network's input features."""
    feats = input_features(sample.rgb, in_features_dim)
    return replace(sample, rgb=None, features=np.ascontiguousarray(feats, np.float32))


def keyed_rng(key: str, seed: int) -> np.random.Generator:
    """The generator of a cloud's evaluation draw: a fixed function of (seed, key)."""
    return np.random.default_rng(key_seed(key, seed))


def draw_rng(key: str, seed: int, draw: int) -> np.random.Generator:
    """The generator of draw number `draw` of a cloud's training input."""
    return np.random.default_rng([key_seed(key, seed), int(draw)])


def content_key(xyz: np.ndarray) -> str:
    """A key for a cloud that has none: a hash of its (canonically ordered) coordinates."""
    return hashlib.blake2b(np.ascontiguousarray(xyz).tobytes(), digest_size=16).hexdigest()


@dataclass(frozen=True)
class InputPipeline:
    """`InputConfig` bound to the network's level-0 grid and the stored clouds' grid."""

    config: InputConfig
    grid_m: float
    """Level-0 grid of the network, metres."""
    source_grid_m: float
    """Grid of the stored clouds (the build's `grid_m`)."""

    @property
    def regrids(self) -> bool:
        """Whether the network's grid is coarser than the stored one (finer: clouds as stored)."""
        return self.grid_m > self.source_grid_m * (1.0 + _GRID_TOLERANCE)

    def place_input(self, cloud: Cloud, key: str | None = None, draw: int | None = None) -> Sample:
        """Stage-2 input: canonical order, re-grid, point cap, features.

        `draw=None` (evaluation): deterministic — the cap is drawn from (seed, key) (from the
        content when there is no key) and the pooling grid is not rotated. `draw=d` (training):
        the d-th of many draws — its own point subset and its own grid rotation (the sample's
        `seed`), so every load of a keyframe differs while draw d is always the same input."""
        sample = canonicalise(sample_of(cloud, name=key or ""))
        if self.regrids:
            sample = regrid(sample, self.grid_m)
        name = content_key(sample.xyz) if key is None else key
        rng = (
            keyed_rng(name, self.config.seed)
            if draw is None
            else draw_rng(name, self.config.seed, draw)
        )
        cap = self.config.max_points
        if cap is not None and len(sample.xyz) > cap:
            sample = cap_points(sample, cap, rng)
        sample = with_features(sample, self.config.in_features_dim)
        return sample if draw is None else replace(sample, seed=int(rng.integers(2**62)))

    def segmentation_input(self, cloud: Cloud, rng: np.random.Generator, name: str = "") -> Sample:
        """Stage-1 input: features and labels, re-grid, a random cap drawn from `rng`, then the
        sample's grid-rotation seed (also from `rng`)."""
        sample = with_features(sample_of(cloud, True, name), self.config.in_features_dim)
        if self.regrids:
            sample = regrid(sample, self.grid_m)
        if self.config.max_points is not None:
            sample = cap_points(sample, self.config.max_points, rng)
        return replace(sample, seed=int(rng.integers(2**62)))

    def to_dict(self) -> dict:
        return {
            "grid_m": self.grid_m,
            "source_grid_m": self.source_grid_m,
            "max_points": self.config.max_points,
            "use_colour": self.config.use_colour,
            "seed": self.config.seed,
        }

    @classmethod
    def from_dict(cls, data: dict) -> InputPipeline:
        data = dict(data)
        grid_m, source = float(data.pop("grid_m")), float(data.pop("source_grid_m"))
        return cls(InputConfig(**data), grid_m, source)
