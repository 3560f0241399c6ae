"""CGiS-Net as a describer: stored clouds → 256-d unit place descriptors (the retrieval contract).

`PlaceDescriber(net, pipeline, name)` prepares each cloud with the deterministic stage-2 input
(`InputPipeline.place_input`: canonical order, re-grid, a point cap seeded by the cloud's key, no
random grid rotation), so a descriptor depends on neither point order nor batch-mates, and repeated
evaluation is identical (a network with the official shadow-as-zero max pool, as imported from the
authors' files, describes one cloud a batch, as their test does). `load_place_describer(path)`
rebuilds one from a stage-2 checkpoint alone.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from cgisnet.data.batch import KPConvBatch, collate_clouds
from cgisnet.data.inputs import InputPipeline
from cgisnet.io.cloud import Cloud
from cgisnet.methods.cgisnet.checkpoint import cgisnet_from_state
from cgisnet.methods.cgisnet.network import CGiSNet
from cgisnet.models.checkpoint import config_dict, load_checkpoint
from cgisnet.models.inference import batched_descriptors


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
        if net.kpconv_cfg.pool_shadow_as_zero:
            # the official max pool makes a cloud depend on its batch-mates: one cloud a batch,
            # as the official test runs (imported checkpoints, methods.cgisnet.authors)
            batch_size = 1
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

    def describe(self, clouds: Sequence[Cloud], keys: Sequence[str] | None = None) -> np.ndarray:
        """(B, dim) float32 unit descriptors; batch- and order-independent."""
        keys = [None] * len(clouds) if keys is None else list(keys)
        device = next(self.net.head.parameters()).device

        def part(items: slice) -> torch.Tensor:
            return self.net(self.batch(clouds[items], keys[items]).to(device))

        return batched_descriptors(self.net, len(clouds), self.batch_size, self.dim, part)

    def describe_points(
        self, clouds: Sequence[Cloud], keys: Sequence[str] | None = None
    ) -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]]]:
        """The descriptors and, from the same pass, every input point's feature
        (`point_features.describe_points`): what re-ranking's network correspondences use."""
        from cgisnet.methods.cgisnet.point_features import describe_points

        return describe_points(self, list(clouds), keys)

    def config(self) -> dict:
        return {
            "method": self.name,
            "kpconv_config": config_dict(self.net.kpconv_cfg),
            "head_config": config_dict(self.net.head.cfg),
            "input_config": self.pipeline.to_dict(),
            "train_encoder": self.net.train_encoder,
        }


def place_describer_from_state(
    state: dict, path: str | Path, device: str | torch.device = "cpu"
) -> PlaceDescriber:
    """The describer of a loaded stage-2 checkpoint (`models.checkpoint.load_checkpoint`), in
    eval mode on `device`."""
    net, pipeline, name = cgisnet_from_state(state, path)
    return PlaceDescriber(net.to(device).eval(), pipeline, name)


def load_place_describer(path: str | Path, device: str | torch.device = "cpu") -> PlaceDescriber:
    """The describer of a stage-2 checkpoint (`best.pt` / `last.pt`), in eval mode on `device`."""
    return place_describer_from_state(load_checkpoint(path, map_location="cpu"), path, device)
