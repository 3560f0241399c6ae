"""PointNetVLAD (Uy & Lee, CVPR 2018) as the [PNV] PyTorch code builds it (docs/paper.md K3.2).

Network, for a batch of clouds (B, N, 3) (every 1×1 convolution of [PNV] is a per-point linear
map, written here as `nn.Linear` on (B, N, C); a BatchNorm2d over (B, C, N, 1) is a BatchNorm1d
over all B·N points):

- STN3d (k = 3, no BN): per-point 3→64→128→1024 with ReLU, max over points, FC 1024→512→256
  with ReLU, FC 256→9 (zero-initialised) + identity; x ← x·T.
- Trunk: 3→64, 64→64 (BN + ReLU each); the feature STN (k = 64, no BN, same layout) x ← x·T₆₄;
  64→64, 64→128 (BN + ReLU); 128→1024 with BN and **no ReLU**; **no max-pool**.
- `NetVLADLoupe(1024, 64, 256, gating, BN)`, which has **no final L2**.

`PointNetVLADDescriber` reads what its config's `reads` says (the keyframe clouds, or the
builder's copy of the authors' 4,096-point clouds, or the 8,192-point ones), brings a cloud of
any size to `num_points` (`prepare_points`), normalises its coordinates as configured, runs the
net in eval mode and L2-normalises the output for the project's L2 database (the net itself has
no final L2; the ranking by L2 of normalised vectors is the ranking by cosine). Checkpoints:
kind `POINTNETVLAD_KIND`, `pointnetvlad_describer`.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from cgisnet.data.inputs import (
    canonicalise,
    cap_points,
    content_key,
    draw_rng,
    keyed_rng,
    sample_of,
)
from cgisnet.io.cloud import Cloud
from cgisnet.io.errors import InputError
from cgisnet.methods.point.describer import (
    PointDescriber,
)
from cgisnet.models.netvlad_loupe import NetVLADLoupe

POINTNETVLAD_KIND = "cgisnet.pointnetvlad/1"
"""The `kind` of a PointNetVLAD checkpoint (`cgisnet train-point --method pointnetvlad`)."""

NORMALISATIONS = ("none", "oxford", "camera")
READS = ("clouds", "points4096", "points8192")


@dataclass(frozen=True)
class PointNetVLADConfig:
    """The network and its input (docs/paper.md K3.2; defaults = [PNV] as CGiS ran it)."""

    num_points: int = 4096
    """Points per cloud fed to the net (see `prepare_points` for how any cloud gets there)."""
    feature_transform: bool = True
    """Apply the 64-D feature STN ([PNV]: True)."""
    feature_dim: int = 1024
    """Width of the last per-point layer (conv5) and NetVLAD's feature size ([PNV]: 1024)."""
    cluster_size: int = 64
    """NetVLAD clusters K."""
    output_dim: int = 256
    """Descriptor size."""
    gating: bool = True
    """Context gating after the reduction."""
    add_batch_norm: bool = True
    """BatchNorm in NetVLAD's assignment, after its reduction and in the gating (else biases)."""
    reads: Literal["clouds", "points4096", "points8192"] = "clouds"
    """What the describer reads (and training loads): "clouds" = the keyframe clouds
    (zero-meaned camera frame, colour); "points4096" = the builder's copy of the authors'
    4,096-point geometry-only clouds (camera frame, not zero-meaned: the CGiS `_sub.bin`
    files, docs/paper.md K3.1); "points8192" = indoor DH3D's 8,192-point clouds (zero-meaned, colour)."""
    normalise: Literal["none", "oxford", "camera"] = "none"
    """Coordinates fed to the net: "none" = as read (the keyframe clouds' zero-meaned camera
    frame; for "points4096" the un-meaned camera frame, i.e. the authors' input, whose loader did
    not normalise: docs/paper.md K3.1, docs/paper.md K3.3); "oxford" = the Oxford benchmark's zero-mean and scale into
    [−1, 1] (max |coordinate| = 1); "camera" = the keyframe cloud's stored centroid added back
    (un-meaned camera frame, as the authors' files; "clouds" only: the other inputs record no
    centroid, and "points4096" is in that frame already)."""
    use_colour: bool = False
    """Also feed r, g, b / 255 beside x, y, z (not [PNV]: its input is geometry only)."""
    sample_seed: int = 0
    """Seed of the point subset / duplicates (mixed with each cloud's key)."""

    def __post_init__(self) -> None:
        for name in ("num_points", "feature_dim", "cluster_size", "output_dim"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.normalise not in NORMALISATIONS:
            raise ValueError(f"normalise must be one of {NORMALISATIONS}, got {self.normalise!r}")
        if self.reads not in READS:
            raise ValueError(f"reads must be one of {READS}, got {self.reads!r}")
        if self.normalise == "camera" and self.reads != "clouds":
            raise ValueError(
                f"normalise='camera' adds back a keyframe cloud's centroid, which {self.reads} "
                "clouds do not record (points4096 are in the camera frame already: use 'none')"
            )

    @property
    def in_channels(self) -> int:
        return 6 if self.use_colour else 3


def _per_point(layer: nn.Module, bn: nn.Module | None, x: torch.Tensor, relu: bool) -> torch.Tensor:
    """`layer` on flat points (B·N, C), then BatchNorm over them (if any), then ReLU (if asked).

    Flat so that no output is a view: ReLU can then run in place (neither a linear layer's nor a
    BatchNorm's backward needs its output), where on a view autograd would copy slices back."""
    y = layer(x)
    if bn is not None:
        y = bn(y)
    return F.relu_(y) if relu else y


class _MaxOverPoints(torch.autograd.Function):
    """`x.max(dim=1).values` of (B, N, C), with a cheaper CPU path: the forward is `amax` (no
    argmax, ~10x faster than `max` over a strided dim) and the backward sends the gradient to
    the points that hold the maximum. Ties get it each (`max` picks one); after a ReLU the only
    practical ties are zeros, whose gradient the ReLU drops anyway."""

    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:
        values = x.amax(dim=1)
        ctx.save_for_backward(x, values)
        return values

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:
        x, values = ctx.saved_tensors
        return (x == values.unsqueeze(1)).to(grad.dtype) * grad.unsqueeze(1)


def max_over_points(x: torch.Tensor) -> torch.Tensor:
    """(B, N, C) → (B, C): the maximum over the points (see `_MaxOverPoints`)."""
    return _MaxOverPoints.apply(x)


class STN(nn.Module):
    """[PNV]'s `STN3d` without BatchNorm: (B, N, in_dim) → (B, k, k) transform (identity at init)."""

    def __init__(self, in_dim: int, k: int) -> None:
        super().__init__()
        self.k = k
        self.point_layers = nn.ModuleList(
            [nn.Linear(in_dim, 64), nn.Linear(64, 128), nn.Linear(128, 1024)]
        )
        self.fc_layers = nn.ModuleList([nn.Linear(1024, 512), nn.Linear(512, 256)])
        self.fc_out = nn.Linear(256, k * k)
        nn.init.zeros_(self.fc_out.weight)  # so the transform starts as the identity
        nn.init.zeros_(self.fc_out.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, n, c = x.shape
        h = x.reshape(b * n, c)
        for layer in self.point_layers:
            h = _per_point(layer, None, h, relu=True)
        g = max_over_points(h.reshape(b, n, -1))
        for layer in self.fc_layers:
            g = F.relu(layer(g))
        t = self.fc_out(g) + torch.eye(self.k, dtype=g.dtype, device=g.device).reshape(1, -1)
        return t.reshape(-1, self.k, self.k)


class PointNetTrunk(nn.Module):
    """(B, N, C) points → (B, N, feature_dim) per-point features (no pooling)."""

    WIDTHS = (64, 64, 64, 128)

    def __init__(
        self, in_channels: int = 3, feature_dim: int = 1024, feature_transform: bool = True
    ):
        super().__init__()
        self.stn = STN(3, 3)
        self.feature_stn = STN(64, 64) if feature_transform else None
        dims = (in_channels, *self.WIDTHS, feature_dim)
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in itertools.pairwise(dims))
        self.bns = nn.ModuleList(nn.BatchNorm1d(b) for b in dims[1:])

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        b, n, _ = points.shape
        xyz = torch.bmm(points[..., :3], self.stn(points[..., :3]))
        x = torch.cat([xyz, points[..., 3:]], dim=-1) if points.shape[-1] > 3 else xyz
        x = x.reshape(b * n, -1)
        last = len(self.layers) - 1
        for i, (layer, bn) in enumerate(zip(self.layers, self.bns, strict=True)):
            x = _per_point(layer, bn, x, relu=i != last)
            if i == 1 and self.feature_stn is not None:  # after conv2, as [PNV]
                x3 = x.reshape(b, n, -1)
                x = torch.bmm(x3, self.feature_stn(x3)).reshape(b * n, -1)
        return x.reshape(b, n, -1)


class PointNetVLAD(nn.Module):
    """(B, N, C) clouds → (B, output_dim) descriptors (not normalised, as [PNV])."""

    def __init__(self, cfg: PointNetVLADConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.trunk = PointNetTrunk(cfg.in_channels, cfg.feature_dim, cfg.feature_transform)
        self.vlad = NetVLADLoupe(
            cfg.feature_dim, cfg.cluster_size, cfg.output_dim, cfg.gating, cfg.add_batch_norm
        )

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        return self.vlad(self.trunk(points))


def build_pointnetvlad(cfg: PointNetVLADConfig, seed: int = 0) -> PointNetVLAD:
    """The network with weights initialised from `seed` (the global RNG is left untouched)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return PointNetVLAD(cfg)


def prepare_points(
    cfg: PointNetVLADConfig, cloud: Cloud, key: str | None = None, draw: int | None = None
) -> np.ndarray:
    """(num_points, in_channels) float32 network input of one cloud.

    Rule: the points are put in canonical order (x, y, z, colour), so nothing depends on the
    stored order. A larger cloud gives a uniform random subset of `num_points` without
    replacement; a smaller one keeps every point and adds `num_points − N` random duplicates
    (drawn with replacement); one of exactly `num_points` is taken whole. The draws come from
    (sample_seed, key) — or the content when there is no key — so evaluation is deterministic;
    `draw = d` (training) is the d-th other draw. Then `normalise` (on the chosen points).
    """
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
    xyz = sample.xyz.astype(np.float64)
    if cfg.normalise == "oxford":
        xyz = xyz - xyz.mean(axis=0)
        xyz = xyz / max(float(np.abs(xyz).max()), 1e-12)
    elif cfg.normalise == "camera":
        if cloud.centroid_camera is None:
            raise InputError(
                f"cloud {key or name}: no camera-frame centroid recorded, which "
                "normalise='camera' needs"
            )
        xyz = xyz + np.asarray(cloud.centroid_camera, np.float64)
    parts = [xyz.astype(np.float32)]
    if cfg.use_colour:
        parts.append(np.asarray(sample.rgb, np.float32) / 255.0)
    return np.ascontiguousarray(np.concatenate(parts, axis=1), dtype=np.float32)


def model_settings(cfg: PointNetVLADConfig) -> dict[str, Any]:
    """The network's main settings, flat (for the report's settings table)."""
    return {
        "reads": cfg.reads,
        "num_points": cfg.num_points,
        "normalise": cfg.normalise,
        "colour": cfg.use_colour,
        "feature_transform": cfg.feature_transform,
        "clusters": cfg.cluster_size,
        "output_dim": cfg.output_dim,
    }


class PointNetVLADDescriber(PointDescriber):
    """A `PointNetVLAD` behind the describer contract (`PointDescriber`)."""

    default_name = "PointNetVLAD"

    def prepare(self, cloud: Cloud, key: str | None) -> np.ndarray:
        return prepare_points(self.cfg, cloud, key)

    def model_settings(self) -> dict[str, Any]:
        return model_settings(self.cfg)
