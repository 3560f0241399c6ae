"""CGiS-Net as a describer: stored clouds → 256-d unit place descriptors (the retrieval contract).

`PlaceDescriber(net, pipeline, name)` prepares each cloud with the deterministic stage-2 input
(`InputPipeline.place_input`: canonical order, re-grid, a point cap seeded by the cloud's key, no
random grid rotation), so a descriptor depends on neither point order nor batch-mates, and repeated
evaluation is identical. `load_place_describer(path)` rebuilds one from a stage-2 checkpoint alone.
"""

from __future__ import annotations

import importlib
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from cgisnet.data.batch import KPConvBatch, collate_clouds
from cgisnet.data.inputs import InputPipeline
from cgisnet.io.cloud import Cloud
from cgisnet.models.cgisnet import CGiSNet
from cgisnet.models.checkpoint import cgisnet_from_state, config_dict, load_checkpoint


class PlaceDescriber:
    """A `CGiSNet` with its input pipeline, behind the describer contract."""

    def __init__(
        self, net: CGiSNet, pipeline: InputPipeline, name: str, batch_size: int = 8
    ) -> None:
        if pipeline.config.in_features_dim != net.kpconv_cfg.in_features_dim:
            raise ValueError(
                f"input features {pipeline.config.in_features_dim} (use_colour="
                f"{pipeline.config.use_colour}) but the encoder takes "
                f"{net.kpconv_cfg.in_features_dim}"
            )
        self.net, self.pipeline, self.name, self.batch_size = net, pipeline, name, batch_size

    @property
    def dim(self) -> int:
        return self.net.dim

    def batch(self, clouds: Sequence[Cloud], keys: Sequence[str | None]) -> KPConvBatch:
        """The network input of `clouds` (deterministic pyramid, no grid rotation)."""
        if len(keys) != len(clouds):
            raise ValueError(f"{len(clouds)} clouds but {len(keys)} keys")
        items = [self.pipeline.place_input(c, k) for c, k in zip(clouds, keys, strict=True)]
        return collate_clouds(items, self.net.kpconv_cfg.pyramid(random_grid_rotation=False))

    @torch.no_grad()
    def describe(self, clouds: Sequence[Cloud], keys: Sequence[str] | None = None) -> np.ndarray:
        """(B, dim) float32 unit descriptors; batch- and order-independent."""
        keys = [None] * len(clouds) if keys is None else list(keys)
        was_training = self.net.training
        self.net.eval()
        device = next(self.net.head.parameters()).device
        out = []
        try:
            for start in range(0, len(clouds), self.batch_size):
                part = slice(start, start + self.batch_size)
                batch = self.batch(clouds[part], keys[part]).to(device)
                out.append(self.net(batch).float().cpu().numpy())
        finally:
            self.net.train(was_training)
        if not out:
            return np.zeros((0, self.dim), np.float32)
        return np.ascontiguousarray(np.concatenate(out), dtype=np.float32)

    def config(self) -> dict:
        return {
            "method": self.name,
            "kpconv_config": config_dict(self.net.kpconv_cfg),
            "head_config": config_dict(self.net.head.cfg),
            "input_config": self.pipeline.to_dict(),
            "train_encoder": self.net.train_encoder,
        }


IMAGE_NETVLAD_KIND = "cgisnet.image_netvlad/1"
"""The `kind` of a checkpoint of the image NetVLAD baseline (`cgisnet train-netvlad`)."""


def load_place_describer(path: str | Path, device: str | torch.device = "cpu") -> PlaceDescriber:
    """The describer of a stage-2 checkpoint (`best.pt` / `last.pt`), in eval mode on `device`."""
    net, pipeline, name = cgisnet_from_state(load_checkpoint(path, map_location="cpu"), path)
    return PlaceDescriber(net.to(device).eval(), pipeline, name)


BASELINE_CHECKPOINTS: dict[str, tuple[str, str]] = {
    IMAGE_NETVLAD_KIND: ("cgisnet.models.image_netvlad", "image_netvlad_describer"),
    "cgisnet.pointnetvlad/1": ("cgisnet.models.pointnetvlad", "pointnetvlad_describer"),
    "cgisnet.indoor_dh3d/1": ("cgisnet.models.dh3d", "indoor_dh3d_describer"),
    "cgisnet.minkloc3d/1": ("cgisnet.models.minkloc3d", "minkloc3d_describer"),
}
"""Checkpoint `kind` of each learned baseline → (module, `f(state, path, device)` that makes its
describer); imported only when such a checkpoint is loaded."""


def load_model_describer(path: str | Path, device: str | torch.device = "cpu"):
    """The describer of any trained checkpoint, by its `kind`: CGiS-Net's stage 2, or a learned
    baseline (`BASELINE_CHECKPOINTS`); in eval mode on `device`."""
    state = load_checkpoint(path, map_location="cpu")
    kind = state.get("kind")
    if isinstance(kind, str) and kind in BASELINE_CHECKPOINTS:
        module, function = BASELINE_CHECKPOINTS[kind]
        return getattr(importlib.import_module(module), function)(state, path, device)
    net, pipeline, name = cgisnet_from_state(state, path)
    return PlaceDescriber(net.to(device).eval(), pipeline, name)
