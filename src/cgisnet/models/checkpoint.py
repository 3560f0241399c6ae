"""Model checkpoints: a network's config travels inside its checkpoint.

A stage-1 checkpoint (written by `train.common.save_checkpoint`) holds at least
`{"model": KPFCNN state_dict, "kpconv_config": kpconv_config_to_dict(cfg), "epoch": int, ...}`;
`load_kpfcnn` rebuilds the network from it (nothing is unpickled: `weights_only=True`).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import torch

from cgisnet.models.config import KPConvConfig
from cgisnet.models.segmentation import KPFCNN
from cgisnet.train.common import load_checkpoint


def kpconv_config_to_dict(cfg: KPConvConfig) -> dict[str, Any]:
    """Plain-data form (tuples become lists) for checkpoints and JSON."""
    return {
        f.name: list(v) if isinstance(v := getattr(cfg, f.name), tuple) else v
        for f in dataclasses.fields(cfg)
    }


def kpconv_config_from_dict(data: dict[str, Any]) -> KPConvConfig:
    """Inverse of `kpconv_config_to_dict`; unknown keys are errors."""
    names = {f.name for f in dataclasses.fields(KPConvConfig)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"kpconv_config: unknown field(s) {unknown}")
    return KPConvConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})


def load_kpfcnn(
    path: str | Path, device: str | torch.device = "cpu"
) -> tuple[KPFCNN, KPConvConfig, dict[str, Any]]:
    """The network of a stage-1 checkpoint (in eval mode), its config and the whole checkpoint."""
    state = load_checkpoint(path, map_location=device)
    for key in ("model", "kpconv_config"):
        if key not in state:
            raise ValueError(f"{path}: {key}: expected a stage-1 (segmentation) checkpoint field")
    cfg = kpconv_config_from_dict(state["kpconv_config"])
    model = KPFCNN(cfg)
    model.load_state_dict(state["model"])
    return model.to(device).eval(), cfg, state
