"""The describe loop and checkpoint fields of the point baselines (PointNetVLAD, MinkLoc3D, DH3D).

PointNetVLAD, MinkLoc3D and Indoor DH3D each bring a cloud to their own fixed input (`prepare`:
point count, normalisation, channels; seeded by the key) and then run the same loop: batches of
`batch_size` in eval mode (BatchNorm's running statistics, so a descriptor depends on neither its
batch-mates nor, the preparation being canonical, its cloud's point order), the network's rows
optionally L2-normalised (for nets without a final L2), the training flag restored.
`PointDescriber` is that loop behind the describer contract; each method's describer says only
how it prepares a cloud, which settings it lists and how it names its descriptor.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from cgisnet.io.cloud import Cloud
from cgisnet.io.config import config_from_dict, config_to_dict
from cgisnet.io.errors import ConfigError, FormatError
from cgisnet.models.checkpoint import load_weights
from cgisnet.models.inference import batched_descriptors

Prepare = Callable[[Cloud, "str | None"], np.ndarray]
"""(cloud, key) → (N, C) float32 network input of one cloud."""


def describe_point_clouds(
    net: nn.Module,
    clouds: Sequence[Cloud],
    keys: Sequence[str] | None,
    prepare: Prepare,
    dim: int,
    batch_size: int = 8,
    l2_normalise: bool = True,
) -> np.ndarray:
    """(B, dim) float32 descriptors of `clouds` (see the module docstring)."""
    keys = [None] * len(clouds) if keys is None else list(keys)
    if len(keys) != len(clouds):
        raise ValueError(f"{len(clouds)} clouds but {len(keys)} keys")
    device = next(net.parameters()).device

    def part(items: slice) -> torch.Tensor:
        x = np.stack([prepare(c, k) for c, k in zip(clouds[items], keys[items], strict=True)])
        desc = net(torch.from_numpy(x).to(device))
        return F.normalize(desc, p=2, dim=1) if l2_normalise else desc

    return batched_descriptors(net, len(clouds), batch_size, dim, part)


class PointDescriber:
    """A point network (its config `net.cfg` with `reads` and `output_dim`) behind the
    describer contract: clouds → (B, output_dim) unit rows, reading what `net.cfg.reads` says.

    Eval mode (BatchNorm's running statistics): a descriptor depends on neither its
    batch-mates nor, the preparation being canonical, its cloud's point order."""

    descriptor = "the network's output, L2-normalised (the net has no final L2)"
    """How the descriptor is made, as `config()` records it."""
    l2_normalise = True
    """Whether the loop L2-normalises the network's rows (False: the net ends in its own L2)."""
    default_name = "point network"
    """`name` when none is given (each method's own name)."""
    default_provenance = "untrained (random init)"
    """`provenance` when none is given."""
    default_batch_size = 8
    """Clouds per forward pass when none is given."""

    def __init__(
        self,
        net: nn.Module,
        name: str | None = None,
        provenance: str | None = None,
        settings: dict[str, Any] | None = None,
        batch_size: int | None = None,
    ) -> None:
        self.net, self.cfg = net, net.cfg
        self.name = self.default_name if name is None else name
        self.batch_size = self.default_batch_size if batch_size is None else batch_size
        self.reads = net.cfg.reads
        self.provenance = self.default_provenance if provenance is None else provenance
        self.settings = {**self.model_settings(), **(settings or {})}

    @property
    def dim(self) -> int:
        return self.cfg.output_dim

    def prepare(self, cloud: Cloud, key: str | None) -> np.ndarray:
        """(N, C) float32 network input of one cloud (its evaluation input)."""
        raise NotImplementedError

    def model_settings(self) -> dict[str, Any]:
        """The network's main settings, flat (for the report's settings table)."""
        return {}

    def describe(self, clouds: Sequence[Cloud], keys: Sequence[str] | None = None) -> np.ndarray:
        return describe_point_clouds(
            self.net, clouds, keys, self.prepare, self.dim, self.batch_size, self.l2_normalise
        )

    def config(self) -> dict[str, Any]:
        return {
            "method": self.name,
            "model_config": config_to_dict(self.cfg),
            "descriptor": self.descriptor,
            "provenance": self.provenance,
            "settings": self.settings,
        }


def point_checkpoint_fields(
    kind: str, net: nn.Module, cfg: Any, name: str, provenance: str, settings: dict[str, Any]
) -> dict[str, Any]:
    """What a point baseline's checkpoint holds to rebuild its describer alone."""
    return {
        "kind": kind,
        "method": name,
        "model": net.state_dict(),
        "model_config": config_to_dict(cfg),
        "provenance": provenance,
        "settings": dict(settings),
    }


def network_from_state(
    state: dict[str, Any],
    path: str | Path,
    kind: str,
    label: str,
    config_cls: type,
    build: Callable[[Any], nn.Module],
) -> tuple[nn.Module, str, str, dict[str, Any]]:
    """(network with its weights, method name, provenance, settings) of a checkpoint written
    with `point_checkpoint_fields`; a field that is missing or does not fit is a FormatError
    naming `path` (`label`: the method, as messages name it)."""
    if state.get("kind") != kind:
        raise FormatError(path, "kind", f"a {label} checkpoint {kind!r}", repr(state.get("kind")))
    for field in ("model", "model_config", "method", "provenance", "settings"):
        if field not in state:
            raise FormatError(path, field, f"a {label} checkpoint field", "missing")
    try:
        cfg = config_from_dict(config_cls, state["model_config"], "model_config")
    except ConfigError as exc:
        raise FormatError(path, "model_config", f"a {config_cls.__name__}", str(exc)) from exc
    net = build(cfg)
    load_weights(net, state["model"], path, "model", "weights matching model_config")
    settings = state["settings"]
    if not isinstance(settings, dict) or not isinstance(state["provenance"], str):
        raise FormatError(
            path,
            "settings",
            "a dict of settings and a provenance string",
            f"{type(settings).__name__}, {type(state['provenance']).__name__}",
        )
    return net, str(state["method"]), state["provenance"], settings
