"""MinkLoc3D's training augmentation ([ML1] `aug_mode = 1`, docs/paper.md K4.2) at a fixed point
count, and the training input of a keyframe (`prepare_minkloc3d`).

Per training load, in this order (parameters of [ML1]'s TrainTransform / TrainSetTransform; the
block's size range is torchvision RandomErasing's defaults, which [ML1]'s RemoveRandomBlock
follows, UNCONFIRMED):
1. jitter: xyz += clip(σ · N(0, 1), ±clip) per point and axis;
2. remove a random fraction U(0, remove_max) of the points;
3. translate the cloud by U(−t, t) per axis;
4. with probability block_p, remove the points inside a random axis-aligned box in x–y (area
   U(block_area) of the cloud's x–y extent, aspect ratio log-uniform in block_ratio, z
   unbounded);
5. rotate by U(±rotate_max_deg) about z, then negate x, and y, each with probability flip_p.

[ML1] runs 5 once per batch (one rotation for every cloud); here each cloud draws its own (a
load is one cloud). The network needs a fixed point count, so a removed point is replaced by a
copy of a kept one: the quantisation merges copies into one voxel, which is exactly the removal.
If nothing would be left, nothing is removed. Rotations and flips are about the coordinate
origin, as [ML1]'s (the camera centre for the 4,096-point clouds; z is the camera's optical
axis there, Oxford's vertical in [ML1]).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cgisnet.data.inputs import canonicalise, content_key, draw_rng, sample_of
from cgisnet.io.cloud import Cloud
from cgisnet.methods.minkloc3d.describer import fixed_points


@dataclass(frozen=True)
class MinkLoc3DAugmentConfig:
    """[ML1]'s aug_mode 1 (module docstring), in the clouds' units (metres here)."""

    jitter_sigma: float = 0.001
    """σ of the per-point Gaussian jitter."""
    jitter_clip: float = 0.002
    """The jitter is clipped to ± this."""
    remove_max: float = 0.1
    """Largest fraction of points removed at random (drawn uniformly in [0, remove_max])."""
    translate_max: float = 0.01
    """Largest translation per axis."""
    block_p: float = 0.4
    """Probability of removing a random x–y block."""
    block_area: tuple[float, float] = (0.02, 0.33)
    """Range of the block's area as a fraction of the cloud's x–y extent."""
    block_ratio: tuple[float, float] = (0.3, 3.3)
    """Range of the block's aspect ratio (log-uniform)."""
    rotate_max_deg: float = 5.0
    """Largest rotation about z, degrees."""
    flip_p: float = 0.25
    """Probability of negating x, and (independently) y."""

    def __post_init__(self) -> None:
        if min(self.jitter_sigma, self.jitter_clip, self.translate_max, self.rotate_max_deg) < 0:
            raise ValueError("jitter, translation and rotation sizes must be >= 0")
        for name in ("remove_max", "block_p", "flip_p"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"{name} must lie in [0, 1], got {getattr(self, name)}")
        (a0, a1), (r0, r1) = self.block_area, self.block_ratio
        if not (0 < a0 <= a1 <= 1 and 0 < r0 <= r1):
            raise ValueError(
                f"need 0 < block_area <= 1 and 0 < block_ratio, ordered; got "
                f"{self.block_area}, {self.block_ratio}"
            )

    def summary(self) -> str:
        """One line for the settings table."""
        return (
            f"[ML1] aug_mode 1: jitter {self.jitter_sigma:g}/{self.jitter_clip:g}, remove <= "
            f"{self.remove_max:g}, translate {self.translate_max:g}, block p "
            f"{self.block_p:g}, rotate {self.rotate_max_deg:g} deg, flip p {self.flip_p:g}"
        )


def _block(xy: np.ndarray, cfg: MinkLoc3DAugmentConfig, rng: np.random.Generator) -> np.ndarray:
    """Which points lie in a random x–y box (step 4)."""
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    extent = hi - lo
    area = rng.uniform(*cfg.block_area) * float(extent[0] * extent[1])
    ratio = math.exp(rng.uniform(math.log(cfg.block_ratio[0]), math.log(cfg.block_ratio[1])))
    size = np.minimum([math.sqrt(area * ratio), math.sqrt(area / ratio)], extent)
    start = lo + rng.uniform(0, 1, 2) * (extent - size)
    return np.all((xy >= start) & (xy <= start + size), axis=1)


def augment_points(
    xyz: np.ndarray, cfg: MinkLoc3DAugmentConfig, rng: np.random.Generator
) -> np.ndarray:
    """A new (N, 3) float32 augmented copy of `xyz` (module docstring)."""
    out = np.array(xyz, dtype=np.float64)
    n = len(out)
    noise = rng.standard_normal((n, 3)) * cfg.jitter_sigma
    out += np.clip(noise, -cfg.jitter_clip, cfg.jitter_clip)
    keep = np.ones(n, bool)
    keep[rng.choice(n, round(n * rng.uniform(0, cfg.remove_max)), replace=False)] = False
    out += rng.uniform(-cfg.translate_max, cfg.translate_max, 3)
    if rng.random() < cfg.block_p:
        keep &= ~_block(out[:, :2], cfg, rng)
    if not keep.any():
        keep[:] = True
    removed = np.flatnonzero(~keep)
    out[removed] = out[rng.choice(np.flatnonzero(keep), len(removed))]
    theta = math.radians(rng.uniform(-cfg.rotate_max_deg, cfg.rotate_max_deg))
    c, s = math.cos(theta), math.sin(theta)
    out = out @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]).T
    for axis in (0, 1):
        if rng.random() < cfg.flip_p:
            out[:, axis] = -out[:, axis]
    return np.ascontiguousarray(out, dtype=np.float32)


def prepare_minkloc3d(model, cloud: Cloud, key: str | None = None, draw: int | None = None):
    """A keyframe's (num_points, 3) network input under `model` (a `MinkLoc3DModelConfig`): the
    evaluation input (`draw` None) or training draw `draw` (its own point subset, then the
    augmentation, both seeded by (key, draw))."""
    points = fixed_points(model.network, cloud, key, draw)
    if draw is None:
        return points
    name = content_key(canonicalise(sample_of(cloud)).xyz) if key is None else key
    rng = draw_rng(f"{name}\x00augment", model.network.sample_seed, draw)
    return augment_points(points, model.augment, rng)
