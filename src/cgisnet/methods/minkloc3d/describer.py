"""MinkLoc3D v1 (Komorowski, WACV 2021) as the CGiS authors ran it: [ML1]'s `MinkFPN_GeM` on
spconv (network: `methods.minkloc3d.network`; docs/paper.md K4).

Input rule (`fixed_points`): a cloud of any size is brought to `num_points` (the authors' loader
asserts exactly 4,096) deterministically — points in canonical order (x, y, z, colour), a larger
cloud gives a uniform random subset without replacement, a smaller one keeps every point and
adds random duplicates (which the quantisation merges, so it is the cloud itself), one of
exactly `num_points` is taken whole; the draws are seeded by (`sample_seed`, key). Coordinates
are used as handed, geometry only (the authors' loader did not normalise; the network's feature
is the constant 1 per voxel). `reads` picks what the describer is handed: "points4096" (the
builder's copy of the authors' 4,096-point camera-frame clouds, the default) or "clouds" (the
keyframe clouds, zero-meaned camera frame).

`MinkLoc3DDescriber` runs the net in eval mode (BatchNorm running statistics, so a descriptor
does not depend on its batch) and **L2-normalises** the output for the project's L2 database:
the net's own GeM output is not normalised ([ML1] `normalize_embeddings=False`). Checkpoints:
kind `MINKLOC3D_KIND`, read back by the registry (`methods.point.spec.PointMethod.load`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch

from cgisnet.data.inputs import (
    canonicalise,
    cap_points,
    content_key,
    draw_rng,
    keyed_rng,
    sample_of,
)
from cgisnet.io.cloud import Cloud
from cgisnet.methods.minkloc3d.network import MinkFPNGeM
from cgisnet.methods.point.describer import (
    PointDescriber,
)

MINKLOC3D_KIND = "cgisnet.minkloc3d/1"
"""The `kind` of a MinkLoc3D checkpoint (`cgisnet train-point --method minkloc3d`)."""

READS = ("points4096", "clouds")
PAPER_QUANTIZATION_M = 0.01
"""[ML1]'s `mink_quantization_size`, applied to the metric clouds (the authors' setting is not
recorded; the default config is UNCONFIRMED but consistent with their near-chance numbers)."""
METRIC_QUANTIZATION_M = 0.04
"""A step that suits the builder's metric clouds (≤ ~100 cells per axis over 4 m; docs/paper.md K4.4)."""


@dataclass(frozen=True)
class MinkLoc3DConfig:
    """The network and its input (docs/paper.md K4.2; defaults = [ML1]'s `minkloc3d.txt`)."""

    quantization_m: float = PAPER_QUANTIZATION_M
    """Voxel size q in the clouds' units (metres here): voxel = floor(xyz / q)."""
    planes: tuple[int, ...] = (32, 64, 64)
    """Output width of each bottom-up level (each: k2 s2 conv + BasicBlocks)."""
    layers: tuple[int, ...] = (1, 1, 1)
    """BasicBlocks per level."""
    num_top_down: int = 1
    """Top-down steps (transposed conv + lateral 1×1) from the coarsest level (0 … levels)."""
    conv0_kernel: int = 5
    """Kernel size of the first (stride-1) convolution, odd."""
    feature_size: int = 256
    """Width of the top-down features (the lateral 1×1 convolutions)."""
    output_dim: int = 256
    """Descriptor size; GeM keeps the width, so it equals `feature_size`."""
    gem_p_init: float = 3.0
    """Initial GeM exponent p (learnable)."""
    num_points: int = 4096
    """Points per cloud fed to the net ([ML1]'s loader asserts exactly 4,096)."""
    reads: Literal["points4096", "clouds"] = "points4096"
    """What the describer reads: the builder's 4,096-point authors' clouds or the keyframe
    clouds (any size, brought to `num_points`)."""
    sample_seed: int = 0
    """Seed of the point subset / duplicates (mixed with each cloud's key)."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.quantization_m) and self.quantization_m > 0):
            raise ValueError(f"quantization_m must be > 0, got {self.quantization_m}")
        if not self.planes or len(self.planes) != len(self.layers):
            raise ValueError(
                f"planes and layers need one entry per level, got {self.planes}, {self.layers}"
            )
        if min(self.planes) < 1 or min(self.layers) < 1:
            raise ValueError(f"planes and layers must be >= 1, got {self.planes}, {self.layers}")
        if not 0 <= self.num_top_down <= len(self.planes):
            raise ValueError(
                f"num_top_down must lie in [0, {len(self.planes)}], got {self.num_top_down}"
            )
        if self.conv0_kernel < 1 or self.conv0_kernel % 2 == 0:
            raise ValueError(f"conv0_kernel must be odd and >= 1, got {self.conv0_kernel}")
        if self.feature_size < 1 or self.output_dim != self.feature_size:
            raise ValueError(
                f"output_dim must equal feature_size (GeM keeps the width), got "
                f"{self.output_dim} and {self.feature_size}"
            )
        if not self.gem_p_init > 0 or self.num_points < 1:
            raise ValueError("gem_p_init must be > 0 and num_points >= 1")
        if self.reads not in READS:
            raise ValueError(f"reads must be one of {READS}, got {self.reads!r}")


def build_minkloc3d(cfg: MinkLoc3DConfig, seed: int = 0) -> MinkFPNGeM:
    """The network with weights initialised from `seed` (the global RNG is left untouched)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return MinkFPNGeM(cfg)


def fixed_points(
    cfg: MinkLoc3DConfig, cloud: Cloud, key: str | None = None, draw: int | None = None
) -> np.ndarray:
    """(num_points, 3) float32 network input of one cloud (module docstring); `draw = d` is the
    d-th training draw instead of the evaluation one."""
    sample = canonicalise(sample_of(cloud, name=key or ""))
    name = content_key(sample.xyz) if key is None else key
    rng = (
        keyed_rng(name, cfg.sample_seed) if draw is None else draw_rng(name, cfg.sample_seed, draw)
    )
    n = len(sample.xyz)
    if n > cfg.num_points:
        sample = cap_points(sample, cfg.num_points, rng)
    elif n < cfg.num_points:
        extra = rng.choice(n, size=cfg.num_points - n, replace=True)
        sample = sample.take(np.concatenate([np.arange(n), np.sort(extra)]))
    return np.ascontiguousarray(sample.xyz, dtype=np.float32)


def model_settings(cfg: MinkLoc3DConfig) -> dict[str, Any]:
    """The network's main settings, flat (for the report's settings table)."""
    return {
        "quantization_m": cfg.quantization_m,
        "num_points": cfg.num_points,
        "reads": cfg.reads,
        "planes": ",".join(map(str, cfg.planes)),
        "layers": ",".join(map(str, cfg.layers)),
        "num_top_down": cfg.num_top_down,
        "conv0_kernel": cfg.conv0_kernel,
        "output_dim": cfg.output_dim,
    }


class MinkLoc3DDescriber(PointDescriber):
    """A `MinkFPNGeM` behind the describer contract (`PointDescriber`); point order does not
    matter to it (quantisation is order-free either way)."""

    descriptor = "the network's GeM output, L2-normalised (the net has no final L2)"
    default_name = "MinkLoc3D"

    def prepare(self, cloud: Cloud, key: str | None) -> np.ndarray:
        return fixed_points(self.cfg, cloud, key)

    def model_settings(self) -> dict[str, Any]:
        return model_settings(self.cfg)

    def config(self) -> dict[str, Any]:
        return {
            **super().config(),
            "gem_p": float(self.net.gem.p.detach().cpu()[0]),
            "backend": "spconv (CPU backward patched: cgisnet.methods.minkloc3d.spconv_cpu)",
        }
