"""A point baseline as the task and the registry see it (`PointMethod`), and the one checkpoint
and describer code of all of them.

A method says how to build its network ((B, N, C) float tensor of fixed-size clouds → (B, D)
descriptors), how to turn a stored cloud into its (N, C) input, its describer class and its
checkpoint `kind`. Everything else — the describer of a training run, the checkpoint's fields,
the describer of a checkpoint, the registry entry — is written once here for all of them.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from cgisnet.methods.method import Method, PaperRow
from cgisnet.methods.point.describer import (
    PointDescriber,
    network_from_state,
    point_checkpoint_fields,
)


def reads_clouds(model_cfg: Any) -> str:
    """`PointMethod.reads` of a method that always reads the keyframe clouds."""
    return "clouds"


def same_settings(model_cfg: Any, settings: dict[str, Any]) -> dict[str, Any]:
    """`PointMethod.settings` of a method that lists the task's settings as they are."""
    return settings


@dataclass(frozen=True)
class PointMethod:
    """What the task needs of one point baseline (`model_cfg` is the config's `model` section)."""

    key: str
    """Registry and command-line name, e.g. "pointnetvlad"."""
    label: str
    """The method as messages name it, e.g. "PointNetVLAD"."""
    kind: str
    """The `kind` of its checkpoints, e.g. "cgisnet.pointnetvlad/1"."""
    config_cls: type
    """Its config dataclass: fields name, model, training (PointTrainingConfig), loop."""
    presets: Mapping[str, Any]
    """Named configs of `config_cls`."""
    default_preset: str
    build_network: Callable[[Any, int], nn.Module]
    """(model_cfg, seed) → network: (B, N, C) float32 → (B, D), not necessarily normalised."""
    network_config_cls: type
    """The class of `net.cfg`, the network's own config (what the checkpoint stores)."""
    network_cls: Callable[[Any], nn.Module]
    """(network config) → the network, its weights then loaded from a checkpoint."""
    describer_cls: type[PointDescriber]
    """Its `PointDescriber`: how a stored cloud becomes its evaluation input."""
    prepare: Callable[..., np.ndarray]
    """(model_cfg, cloud, key, draw) → (N, C) float32 input; draw None = the evaluation input."""
    step_loss: Callable[..., tuple[torch.Tensor, torch.Tensor]] | None = None
    """Optional loss of one step: (net, batch, group, sampler, cfg) → (objective, per-item
    losses ≥ 0), `batch` stacking the members of the tuples `group` as `tuple_losses` does and
    `sampler` (`data.tuples.TupleSampler`) knowing every keyframe's positives, negatives and
    scene; the metrics average the per-item losses and count the non-zero ones. None: the lazy
    quadruplet of each tuple (`tuple_losses`; objective = their mean)."""
    reads: Callable[[Any], str] = reads_clouds
    """(model_cfg) → what its describer reads, which training loads too (`INPUT_NAMES`):
    "clouds" (`Manifest.cloud_path`) or "points4096" / "points8192" (`Manifest.points_path`,
    read by `retrieval.describe.read_points_ply`)."""
    settings: Callable[[Any, dict[str, Any]], dict[str, Any]] = same_settings
    """(model_cfg, the task's settings) → the settings its describer and checkpoint list."""

    def describer(
        self, net: nn.Module, model_cfg: Any, name: str, provenance: str, settings: dict[str, Any]
    ) -> PointDescriber:
        """The describer of a network being trained."""
        return self.describer_cls(net, name, provenance, self.settings(model_cfg, settings))

    def checkpoint_fields(
        self, net: nn.Module, model_cfg: Any, name: str, provenance: str, settings: dict[str, Any]
    ) -> dict[str, Any]:
        """What a checkpoint holds to rebuild the describer alone; the weights are "model"
        (`net.state_dict()`, which the task resumes from)."""
        settings = self.settings(model_cfg, settings)
        return point_checkpoint_fields(self.kind, net, net.cfg, name, provenance, settings)

    def load(
        self, state: dict[str, Any], path: str | Path, device: str | torch.device = "cpu"
    ) -> PointDescriber:
        """The describer of a loaded checkpoint (`load_checkpoint`), in eval mode on `device`; a
        field that is missing or does not fit is a FormatError naming `path`."""
        net, name, provenance, settings = network_from_state(
            state, path, self.kind, self.label, self.network_config_cls, self.network_cls
        )
        return self.describer_cls(net.to(device).eval(), name, provenance, settings)

    def registered(self, title: str, paper_rows: tuple[PaperRow, ...] = ()) -> Method:
        """This method's registry entry: `cgisnet train-point --method KEY`, its checkpoints'
        describer, the inputs its presets read."""
        return Method(
            name=self.key,
            title=title,
            kinds=(self.kind,),
            load=self.load,
            config_cls=self.config_cls,
            presets=self.presets,
            default_preset=self.default_preset,
            train=partial(train_point_method, self),
            reads=lambda cfg: self.reads(cfg.model),
            paper_rows=paper_rows,
        )


def train_point_method(method: PointMethod, *args: Any, **kwargs: Any) -> dict[str, Any]:
    """`methods.point.task.train_point_baseline` of `method` (imported when a run starts)."""
    from cgisnet.methods.point.task import train_point_baseline

    return train_point_baseline(method, *args, **kwargs)
