"""CGiS-Net = the frozen semantic encoder (from stage 1) + the place head (SPEC Part 2 C).

`CGiSNet(encoder, head)`: `forward(batch) -> (B, 256)` unit descriptors. The encoder is frozen and
kept in eval mode (BatchNorm uses its running statistics, SPEC G.9) unless `train_encoder` (the
"w/o semantics" variant, whose encoder is trained by the place loss). Encoder and head are separate:
`encode(batch)` gives the level taps, `head(taps, lengths)` aggregates them — which is what lets
stage 2 cache the taps.

Inputs (`PlaceInputConfig`, `prepare_cloud`) are deterministic (SPEC Part 3 item 5): points are put
in a canonical order, re-gridded to the encoder's level-0 grid when it is coarser than the stored
clouds', capped by a subset seeded by the cloud's key, and never see a random grid rotation. So a
descriptor depends on neither point order nor batch-mates, and repeated evaluation is identical.

`CGiSNet` implements the describer contract (`name`, `dim`, `describe`, `config`) used by
`cgisnet evaluate`; `load_place_describer(path)` rebuilds one from a stage-2 checkpoint alone.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from cgisnet.build.ply import Cloud
from cgisnet.data.batch import KPConvBatch, collate_clouds
from cgisnet.data.clouds import input_features
from cgisnet.geometry.grid import grid_subsample
from cgisnet.models.checkpoint import kpconv_config_from_dict, kpconv_config_to_dict
from cgisnet.models.config import KPConvConfig
from cgisnet.models.encoder import KPEncoder
from cgisnet.models.place_head import PlaceHead, PlaceHeadConfig
from cgisnet.models.segmentation import KPFCNN
from cgisnet.train.common import load_checkpoint, resolve_device

log = logging.getLogger(__name__)

PLACE_CHECKPOINT_KIND = "cgisnet.place/1"


@dataclass(frozen=True)
class PlaceInputConfig:
    """How a stored keyframe cloud becomes the network's input."""

    grid_m: float = 0.04
    """Level-0 grid of the encoder in metres; clouds stored on a finer grid are re-gridded to it."""
    source_grid_m: float = 0.04
    """Grid of the stored clouds (the build's `grid_m`); no re-gridding unless `grid_m` is coarser."""
    max_points: int | None = 9000
    """Point cap: clouds with more points keep a subset of this many, seeded by (seed, key)."""
    use_colour: bool = True
    """Features [1, r, g, b] (colour in [0, 1]) if True, else [1] (SPEC A.6)."""
    seed: int = 0
    """Mixed with each cloud's key to seed its point subset."""

    @property
    def in_features_dim(self) -> int:
        return 4 if self.use_colour else 1

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PlaceInputConfig:
        return cls(**_known_fields(cls, data, "input_config"))


def _known_fields(cls, data: dict[str, Any], what: str) -> dict[str, Any]:
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"{what}: unknown field(s) {unknown}")
    return {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}


def head_config_to_dict(cfg: PlaceHeadConfig) -> dict[str, Any]:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(cfg).items()}


def head_config_from_dict(data: dict[str, Any]) -> PlaceHeadConfig:
    return PlaceHeadConfig(**_known_fields(PlaceHeadConfig, data, "head_config"))


def cloud_seed(key: str, seed: int) -> int:
    """A 64-bit seed from (seed, key), stable across processes (no Python hash())."""
    digest = hashlib.blake2b(f"{seed}\x00{key}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "little")


def prepare_cloud(
    cloud: Cloud, cfg: PlaceInputConfig, key: str | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(xyz (N, 3) float32, features (N, 1 or 4) float32) of one cloud, deterministically.

    Without a key the cap is seeded by the cloud's content (its canonically ordered coordinates).
    """
    xyz = np.asarray(cloud.xyz, np.float32)
    rgb = np.asarray(cloud.rgb, np.float32)
    if len(xyz) == 0:
        raise ValueError(f"cloud {key or ''}: no points")
    # Canonical order (by x, y, z, then colour): the input order cannot matter downstream.
    order = np.lexsort((rgb[:, 2], rgb[:, 1], rgb[:, 0], xyz[:, 2], xyz[:, 1], xyz[:, 0]))
    xyz, rgb = xyz[order], rgb[order]
    if cfg.grid_m > cfg.source_grid_m * (1.0 + 1e-6):
        xyz, rgb, _ = grid_subsample(xyz, cfg.grid_m, features=rgb)
    if cfg.max_points is not None and len(xyz) > cfg.max_points:
        if key is None:
            key = hashlib.blake2b(np.ascontiguousarray(xyz).tobytes(), digest_size=16).hexdigest()
        rng = np.random.default_rng(cloud_seed(key, cfg.seed))
        keep = np.sort(rng.choice(len(xyz), cfg.max_points, replace=False))
        xyz, rgb = xyz[keep], rgb[keep]
    feats = input_features(rgb, cfg.in_features_dim)  # the stage-1 features (SPEC A.6)
    return np.ascontiguousarray(xyz), np.ascontiguousarray(feats, dtype=np.float32)


def make_encoder(cfg: KPConvConfig) -> KPEncoder:
    """A KP-FCNN encoder initialised exactly as `KPFCNN(cfg).encoder` (same seeded RNG)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(cfg.seed)
        return KPEncoder(cfg)


def make_head(cfg: PlaceHeadConfig, seed: int) -> PlaceHead:
    """A place head initialised from `seed` (the global RNG is left untouched)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return PlaceHead(cfg)


class CGiSNet(nn.Module):
    """Encoder (frozen unless `train_encoder`) + place head; a `Describer` too."""

    def __init__(
        self,
        encoder: KPEncoder | KPFCNN,
        head: PlaceHead,
        input_cfg: PlaceInputConfig | None = None,
        train_encoder: bool = False,
        name: str = "CGiS-Net",
    ) -> None:
        super().__init__()
        self.encoder = encoder.encoder if isinstance(encoder, KPFCNN) else encoder
        self.head = head
        self.kpconv_cfg: KPConvConfig = self.encoder.cfg
        self.input_cfg = input_cfg or PlaceInputConfig(
            grid_m=self.kpconv_cfg.first_subsampling_dl_m,
            use_colour=self.kpconv_cfg.in_features_dim == 4,
        )
        self.train_encoder = train_encoder
        self.name = name
        self.describe_batch_size = 8
        if self.input_cfg.in_features_dim != self.kpconv_cfg.in_features_dim:
            raise ValueError(
                f"input features {self.input_cfg.in_features_dim} (use_colour="
                f"{self.input_cfg.use_colour}) but the encoder takes "
                f"{self.kpconv_cfg.in_features_dim}"
            )
        for lvl in head.cfg.levels:
            if head.cfg.level_dims[lvl] != self.encoder.level_dims[lvl]:
                raise ValueError(
                    f"head expects {head.cfg.level_dims[lvl]} channels at level {lvl}, "
                    f"the encoder gives {self.encoder.level_dims[lvl]}"
                )
        if not train_encoder:
            self.encoder.requires_grad_(False)
            self.encoder.eval()

    @property
    def dim(self) -> int:
        return self.head.cfg.out_dim

    def train(self, mode: bool = True) -> CGiSNet:
        super().train(mode)
        if not self.train_encoder:
            self.encoder.eval()  # frozen: BatchNorm keeps its stage-1 running statistics
        return self

    def encode(self, batch: KPConvBatch) -> tuple[torch.Tensor, ...]:
        """The encoder's level taps; no autograd graph unless the encoder is trained."""
        with torch.set_grad_enabled(self.train_encoder and torch.is_grad_enabled()):
            return self.encoder(batch)

    def forward(self, batch: KPConvBatch) -> torch.Tensor:
        return self.head(self.encode(batch), batch.lengths)

    def collate(self, clouds: Sequence[Cloud], keys: Sequence[str] | None = None) -> KPConvBatch:
        """The network input of `clouds` (deterministic pyramid, no grid rotation)."""
        keys = [None] * len(clouds) if keys is None else list(keys)
        if len(keys) != len(clouds):
            raise ValueError(f"{len(clouds)} clouds but {len(keys)} keys")
        items = [prepare_cloud(c, self.input_cfg, k) for c, k in zip(clouds, keys, strict=True)]
        return collate_clouds(items, self.kpconv_cfg.pyramid(random_grid_rotation=False))

    @torch.no_grad()
    def describe(self, clouds: Sequence[Cloud], keys: Sequence[str] | None = None) -> np.ndarray:
        """(B, dim) float32 unit descriptors; batch- and order-independent."""
        was_training = self.training
        self.eval()
        device = next(self.head.parameters()).device
        out = []
        try:
            for start in range(0, len(clouds), self.describe_batch_size):
                part = slice(start, start + self.describe_batch_size)
                batch = self.collate(clouds[part], None if keys is None else keys[part])
                out.append(self(batch.to(device)).float().cpu().numpy())
        finally:
            self.train(was_training)
        if not out:
            return np.zeros((0, self.dim), np.float32)
        return np.ascontiguousarray(np.concatenate(out), dtype=np.float32)

    def config(self) -> dict:
        return {
            "method": self.name,
            "kpconv_config": kpconv_config_to_dict(self.kpconv_cfg),
            "head_config": head_config_to_dict(self.head.cfg),
            "input_config": self.input_cfg.to_dict(),
            "train_encoder": self.train_encoder,
        }

    def checkpoint_fields(self) -> dict[str, Any]:
        """What a stage-2 checkpoint needs to rebuild this network alone."""
        return {
            "kind": PLACE_CHECKPOINT_KIND,
            "encoder": self.encoder.state_dict(),
            "head": self.head.state_dict(),
            **self.config(),
        }


def cgisnet_from_state(state: dict[str, Any], source: str | Path = "checkpoint") -> CGiSNet:
    """Rebuild a `CGiSNet` from `checkpoint_fields()` (as stored in a stage-2 checkpoint)."""
    if state.get("kind") != PLACE_CHECKPOINT_KIND:
        raise ValueError(
            f"{source}: kind: expected a stage-2 (place) checkpoint {PLACE_CHECKPOINT_KIND!r}, "
            f"found {state.get('kind')!r}"
        )
    for field in ("encoder", "head", "kpconv_config", "head_config", "input_config"):
        if field not in state:
            raise ValueError(f"{source}: {field}: missing from the stage-2 checkpoint")
    encoder = make_encoder(kpconv_config_from_dict(state["kpconv_config"]))
    encoder.load_state_dict(state["encoder"])
    head = make_head(head_config_from_dict(state["head_config"]), 0)
    head.load_state_dict(state["head"])
    return CGiSNet(
        encoder,
        head,
        PlaceInputConfig.from_dict(state["input_config"]),
        train_encoder=bool(state.get("train_encoder", False)),
        name=str(state.get("method", "CGiS-Net")),
    )


def load_place_describer(path: str | Path, device: str | torch.device = "auto") -> CGiSNet:
    """The network of a stage-2 checkpoint (`best.pt` / `last.pt`), in eval mode, on `device`."""
    dev = resolve_device(device) if isinstance(device, str) else device
    net = cgisnet_from_state(load_checkpoint(path, map_location="cpu"), path)
    return net.to(dev).eval()
