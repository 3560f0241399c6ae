"""Checkpoints: atomic writes, `weights_only` reads, and the networks' configs inside them.

A checkpoint is a dict of tensors and plain data written by `save_checkpoint` (atomically: temp
file, fsync, rename) and read by `load_checkpoint` with `torch.load(weights_only=True)` — nothing
is unpickled beyond tensors and plain containers. Each network's config travels inside:

- stage 1: `{"model": KPFCNN state_dict, "kpconv_config": {...}, ...}` → `load_kpfcnn`;
- stage 2: `place_checkpoint_fields(...)`: `kind`, `encoder`, `head`, `kpconv_config`,
  `head_config`, `input_config`, `train_encoder`, `method` → `load_cgisnet`.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import torch

from cgisnet.data.inputs import InputPipeline
from cgisnet.io.atomic import atomic_open
from cgisnet.io.errors import FormatError, MissingInputError
from cgisnet.models.cgisnet import CGiSNet, make_encoder, make_head
from cgisnet.models.config import KPConvConfig
from cgisnet.models.place_head import PlaceHeadConfig
from cgisnet.models.segmentation import KPFCNN

CHECKPOINT_FORMAT = 1
PLACE_CHECKPOINT_KIND = "cgisnet.place/1"


def save_checkpoint(path: str | Path, state: dict[str, Any]) -> Path:
    """Write `state` (state dicts, epoch, RNG, config …) atomically and flushed to disk."""
    path = Path(path)
    with atomic_open(path, "wb", fsync=True) as f:
        torch.save({"format": CHECKPOINT_FORMAT, **state}, f)
    return path


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint with `weights_only=True`; a missing or damaged file names itself."""
    path = Path(path)
    if not path.is_file():
        raise MissingInputError(f"checkpoint {path} does not exist")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except (
        Exception
    ) as exc:  # torch raises many types for a damaged zip/pickle: all mean "bad file"
        raise FormatError(path, "file", "a readable cgisnet checkpoint", str(exc)[:300]) from exc
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise FormatError(path, "format", f"a cgisnet checkpoint of format {CHECKPOINT_FORMAT}")
    return state


def config_dict(cfg: Any) -> dict[str, Any]:
    """A config dataclass as plain data (tuples become lists) for checkpoints and JSON."""
    return {
        f.name: list(v) if isinstance(v := getattr(cfg, f.name), tuple) else v
        for f in dataclasses.fields(cfg)
    }


def _config_from(cls, data: Any, path: str | Path, field: str):
    from cgisnet.io.config import config_from_dict

    return config_from_dict(cls, data, f"{path}: {field}")


def load_kpfcnn(
    path: str | Path, device: str | torch.device = "cpu"
) -> tuple[KPFCNN, KPConvConfig, dict[str, Any]]:
    """The network of a stage-1 checkpoint (in eval mode), its config and the whole checkpoint."""
    state = load_checkpoint(path, map_location=device)
    for key in ("model", "kpconv_config"):
        if key not in state:
            raise FormatError(path, key, "a stage-1 (segmentation) checkpoint field", "missing")
    cfg = _config_from(KPConvConfig, state["kpconv_config"], path, "kpconv_config")
    model = KPFCNN(cfg)
    _load_state(model, state["model"], path, "model")
    return model.to(device).eval(), cfg, state


def _load_state(module: torch.nn.Module, state: Any, path: str | Path, field: str) -> None:
    try:
        module.load_state_dict(state)
    except (RuntimeError, TypeError, AttributeError) as exc:  # shape or key mismatch
        raise FormatError(path, field, "weights matching its config", str(exc)[:300]) from exc


def place_checkpoint_fields(net: CGiSNet, pipeline: InputPipeline, method: str) -> dict[str, Any]:
    """What a stage-2 checkpoint needs to rebuild its network and input pipeline alone."""
    return {
        "kind": PLACE_CHECKPOINT_KIND,
        "method": method,
        "encoder": net.encoder.state_dict(),
        "head": net.head.state_dict(),
        "kpconv_config": config_dict(net.kpconv_cfg),
        "head_config": config_dict(net.head.cfg),
        "input_config": pipeline.to_dict(),
        "train_encoder": net.train_encoder,
    }


def cgisnet_from_state(
    state: dict[str, Any], source: str | Path = "checkpoint"
) -> tuple[CGiSNet, InputPipeline, str]:
    """(network, input pipeline, method name) of `place_checkpoint_fields` as stored."""
    if state.get("kind") != PLACE_CHECKPOINT_KIND:
        raise FormatError(
            source, "kind", f"a stage-2 (place) checkpoint {PLACE_CHECKPOINT_KIND!r}",
            repr(state.get("kind")),
        )  # fmt: skip
    for field in ("encoder", "head", "kpconv_config", "head_config", "input_config"):
        if field not in state:
            raise FormatError(source, field, "a stage-2 checkpoint field", "missing")
    encoder = make_encoder(_config_from(KPConvConfig, state["kpconv_config"], source, "kpconv"))
    _load_state(encoder, state["encoder"], source, "encoder")
    head = make_head(_config_from(PlaceHeadConfig, state["head_config"], source, "head_config"), 0)
    _load_state(head, state["head"], source, "head")
    try:
        pipeline = InputPipeline.from_dict(state["input_config"])
    except (KeyError, TypeError, ValueError) as exc:
        raise FormatError(source, "input_config", "an input pipeline", str(exc)) from exc
    net = CGiSNet(encoder, head, train_encoder=bool(state.get("train_encoder", False)))
    return net, pipeline, str(state.get("method", "CGiS-Net"))


def load_cgisnet(
    path: str | Path, device: str | torch.device = "cpu"
) -> tuple[CGiSNet, InputPipeline, str]:
    """The network of a stage-2 checkpoint (`best.pt` / `last.pt`) in eval mode on `device`."""
    net, pipeline, name = cgisnet_from_state(load_checkpoint(path, map_location="cpu"), path)
    return net.to(device).eval(), pipeline, name
