"""CGiS-Net's stage-2 checkpoint: what it holds and how the network comes back from it alone.

`place_checkpoint_fields` writes `kind` ("cgisnet.place/1"), `method`, the encoder and head
weights, `kpconv_config`, `head_config`, `input_config` and `train_encoder`;
`cgisnet_from_state` rebuilds the network and its input pipeline from them, every missing or
ill-fitting field a `FormatError` naming the file and the field (`models.checkpoint`'s helpers).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from cgisnet.data.inputs import InputConfig, InputPipeline
from cgisnet.io.errors import FormatError
from cgisnet.methods.cgisnet.network import CGiSNet, make_encoder, make_head
from cgisnet.methods.cgisnet.place_head import PlaceHeadConfig
from cgisnet.models.checkpoint import (
    built_or_error,
    config_dict,
    config_from_field,
    kpconv_config_of,
    load_checkpoint,
    load_weights,
    require_fields,
)

PLACE_CHECKPOINT_KIND = "cgisnet.place/1"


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
            source,
            "kind",
            f"a stage-2 (place) checkpoint {PLACE_CHECKPOINT_KIND!r}",
            repr(state.get("kind")),
        )
    require_fields(
        state,
        source,
        ("encoder", "head", "kpconv_config", "head_config", "input_config"),
        "stage-2",
    )
    kpconv = kpconv_config_of(state, source)
    encoder = built_or_error(source, "kpconv_config", lambda: make_encoder(kpconv))
    load_weights(encoder, state["encoder"], source, "encoder")
    head_cfg = config_from_field(PlaceHeadConfig, state["head_config"], source, "head_config")
    head = built_or_error(source, "head_config", lambda: make_head(head_cfg, 0))
    load_weights(head, state["head"], source, "head")
    pipeline = _pipeline_from(state["input_config"], source)
    train_encoder = bool(state.get("train_encoder", False))
    net = built_or_error(source, "head_config", lambda: CGiSNet(encoder, head, train_encoder))
    return net, pipeline, str(state.get("method", "CGiS-Net"))


def _pipeline_from(data: Any, source: str | Path) -> InputPipeline:
    """`InputPipeline.from_dict`, strictly: every key and type checked against `InputConfig`."""
    field = "input_config"
    if not isinstance(data, dict):
        raise FormatError(source, field, "an input pipeline object", type(data).__name__)
    rest = dict(data)
    grids = [rest.pop(key, None) for key in ("grid_m", "source_grid_m")]
    if not all(isinstance(g, int | float) and not isinstance(g, bool) and g > 0 for g in grids):
        raise FormatError(source, field, "positive numbers grid_m and source_grid_m", repr(grids))
    cfg = config_from_field(InputConfig, rest, source, field)
    return built_or_error(
        source, field, lambda: InputPipeline(cfg, float(grids[0]), float(grids[1]))
    )


def load_cgisnet(
    path: str | Path, device: str | torch.device = "cpu"
) -> tuple[CGiSNet, InputPipeline, str]:
    """The network of a stage-2 checkpoint (`best.pt` / `last.pt`) in eval mode on `device`."""
    net, pipeline, name = cgisnet_from_state(load_checkpoint(path, map_location="cpu"), path)
    return net.to(device).eval(), pipeline, name
