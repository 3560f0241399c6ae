"""The authors' CGiS-Net files, read: `parameters.txt` → our configs, their parameter names → ours.

The official code (KPConv-PyTorch's `KPFCNN`, CGiS-Net's `PRNet`; docs/paper.md A–C) saves a
training log as `<log>/parameters.txt` (its `Config.save`: one `name = value…` line per field) and
`<log>/checkpoints/{current_chkp,chkp_XXXX}.tar` (`torch.save` of `epoch`, `model_state_dict`,
`optimizer_state_dict`, `saving_path`). Stage 1's state dict is the whole KP-FCNN, stage 2's is
the head alone (its encoder is the stage-1 log named by `KPlog`).

Names, theirs → ours (`stage1_names`, `stage2_names`); everything else is the same module tree:

- `encoder_blocks.i.…` → `encoder.blocks.i.…`, `decoder_blocks.i.…` → `decoder.blocks.i.…`, a
  block's `KPConv` → `kpconv` (its `weights`, `kernel_points`, `offset_conv.*`, `offset_bias`);
  `batch_norm.batch_norm.*` (BatchNorm with running statistics) and `batch_norm.bias` (no BN)
  as they are; `head_mlp`, `head_softmax` as they are;
- `FC_k.mlp.weight` / `FC_k.batch_norm.bias` → `projections.<k−1>.linear.weight` / `.bias`;
  `vlad_layer.FC_1` → `netvlad.assignment`, `vlad_layer.cluster_centers` → `netvlad.centres`,
  `vlad_layer.FC_2` → `netvlad.reduction`.

Configs: the network's geometry and widths come from `parameters.txt` (read as their `Config.load`
reads it, the base `Config`'s defaults for absent lines); what the code does not support is
refused by name (another `KP_influence`, `aggregation_mode`, modulated kernels, blocks outside
the CGiS-Net set, context gating). `pool_shadow_as_zero` is set: their strided max pool reads a
missing neighbour as 0 (docs/paper.md A.3, `cgisnet.kpconv.pooling`).
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cgisnet.io.errors import FormatError
from cgisnet.methods.cgisnet.place_head import PlaceHeadConfig
from cgisnet.models.config import KPConvConfig

PARAMETERS = "parameters.txt"
HEAD_LEVELS = {5: (0, 1, 2, 3, 4), 3: (2, 3, 4), 1: (4,)}
"""PRNet's `num_feat` → the encoder levels feeding the head (docs/paper.md C.2)."""

# The base `Config` of the official code (utils/config.py): what an absent line means.
_DEFAULTS: dict[str, Any] = {
    "in_points_dim": 3,
    "in_features_dim": 1,
    "first_features_dim": 64,
    "use_batch_norm": True,
    "batch_norm_momentum": 0.99,
    "num_kernel_points": 15,
    "first_subsampling_dl": 0.02,
    "conv_radius": 2.5,
    "deform_radius": 5.0,
    "KP_extent": 1.0,
    "KP_influence": "linear",
    "aggregation_mode": "sum",
    "modulated": False,
    "max_in_points": 0,
    "max_val_points": 50000,
    "deform_fitting_power": 1.0,
    "deform_lr_factor": 0.1,
    "repulse_extent": 1.0,
    "KPlog": "",
    "num_feat": 5,
}
_SUPPORTED_BLOCKS = {
    "simple",
    "resnetb",
    "resnetb_strided",
    "resnetb_deformable",
    "resnetb_deformable_strided",
    "nearest_upsample",
    "unary",
}


@dataclass(frozen=True)
class AuthorsConfig:
    """The fields of an official `parameters.txt` that decide what the weights compute."""

    architecture: tuple[str, ...]
    values: Mapping[str, Any]
    source: str

    def get(self, name: str) -> Any:
        return self.values.get(name, _DEFAULTS.get(name))

    @property
    def encoder_blocks(self) -> tuple[str, ...]:
        first_up = next(
            (i for i, b in enumerate(self.architecture) if "upsample" in b), len(self.architecture)
        )
        return self.architecture[:first_up]

    @property
    def decoder_blocks(self) -> tuple[str, ...]:
        return self.architecture[len(self.encoder_blocks) :]


def _typed(name: str, token: str, source: str) -> Any:
    default = _DEFAULTS.get(name)
    try:
        if isinstance(default, bool):
            return bool(int(token))
        if isinstance(default, int):
            return int(token)
        if isinstance(default, float):
            return float(token)
    except ValueError:
        kind = f"a {type(default).__name__} (as the official Config.save writes it)"
        raise FormatError(source, name, kind, token) from None
    return token


def parse_parameters(text: str, source: str | Path = PARAMETERS) -> AuthorsConfig:
    """An official `parameters.txt` as its `Config.load` reads it: `name = value …` lines, `#`
    lines and lines without a value skipped; fields this module does not use are ignored."""
    source = str(source)
    values: dict[str, Any] = {}
    architecture: tuple[str, ...] = ()
    for line in text.splitlines():
        tokens = line.split()
        if len(tokens) <= 2 or tokens[0].startswith("#") or tokens[1] != "=":
            continue
        name, rest = tokens[0], tokens[2:]
        if name == "architecture":
            architecture = tuple(rest)
        elif name == "num_classes":
            values[name] = [int(t) for t in rest] if len(rest) > 1 else int(rest[0])
        elif name in _DEFAULTS:
            values[name] = _typed(name, rest[0], source)
    if not architecture:
        raise FormatError(source, "architecture", "the network's block list", "no such line")
    unknown = sorted(set(architecture) - _SUPPORTED_BLOCKS)
    if unknown:
        raise FormatError(
            source, "architecture", f"CGiS-Net's blocks {sorted(_SUPPORTED_BLOCKS)}", str(unknown)
        )
    return AuthorsConfig(architecture, values, source)


def _refuse_unsupported(cfg: AuthorsConfig) -> None:
    for name, wanted in (
        ("KP_influence", "linear"),
        ("aggregation_mode", "sum"),
        ("modulated", False),
        ("in_points_dim", 3),
    ):
        if cfg.get(name) != wanted:
            raise FormatError(
                cfg.source, name, f"{wanted!r} (the only value CGiS-Net uses)", repr(cfg.get(name))
            )


def kpconv_config(
    cfg: AuthorsConfig, num_classes: int, neighbor_limits: tuple[int, ...] | None = None
) -> KPConvConfig:
    """Our `KPConvConfig` computing what the authors' KPFCNN of `cfg` computes."""
    _refuse_unsupported(cfg)
    try:
        return KPConvConfig(
            in_features_dim=cfg.get("in_features_dim"),
            first_features_dim=cfg.get("first_features_dim"),
            num_kernel_points=cfg.get("num_kernel_points"),
            first_subsampling_dl_m=cfg.get("first_subsampling_dl"),
            conv_radius=cfg.get("conv_radius"),
            deform_radius=cfg.get("deform_radius"),
            kp_extent=cfg.get("KP_extent"),
            encoder_blocks=cfg.encoder_blocks,
            decoder_blocks=cfg.decoder_blocks,
            use_batch_norm=cfg.get("use_batch_norm"),
            batch_norm_momentum=cfg.get("batch_norm_momentum"),
            deform_fitting_power=cfg.get("deform_fitting_power"),
            repulse_extent=cfg.get("repulse_extent"),
            deform_lr_factor=cfg.get("deform_lr_factor"),
            neighbor_limits=neighbor_limits,
            pool_shadow_as_zero=True,
            num_classes=num_classes,
            relu_on_logits=True,
        )
    except ValueError as exc:
        raise FormatError(cfg.source, "network", "a network cgisnet can build", str(exc)) from None


def head_config(
    cfg: AuthorsConfig, state: Mapping[str, Any], level_dims: tuple[int, ...]
) -> PlaceHeadConfig:
    """Our `PlaceHeadConfig` for PRNet's `num_feat` and the sizes its state dict holds."""
    num_feat = cfg.get("num_feat")
    if num_feat not in HEAD_LEVELS:
        raise FormatError(cfg.source, "num_feat", "5, 3 or 1 (PRNet's choices)", repr(num_feat))
    if any(k.startswith("vlad_layer.context_gating") for k in state):
        raise FormatError(cfg.source, "vlad_layer", "NetVLAD without context gating (CGiS-Net)")
    centres = state.get("vlad_layer.cluster_centers")
    reduction = state.get("vlad_layer.FC_2.weight")
    if centres is None or reduction is None:
        raise FormatError(cfg.source, "model_state_dict", "PRNet's vlad_layer", "missing")
    return PlaceHeadConfig(
        levels=HEAD_LEVELS[num_feat],
        level_dims=tuple(level_dims),
        num_clusters=int(centres.shape[1]),
        out_dim=int(reduction.shape[0]),
    )


_STAGE1 = ((r"^encoder_blocks\.", "encoder.blocks."), (r"^decoder_blocks\.", "decoder.blocks."))


def stage1_names(state: Mapping[str, Any]) -> dict[str, Any]:
    """A KPFCNN state dict under our `KPFCNN`'s names."""
    out = {}
    for name, value in state.items():
        new = name
        for pattern, repl in _STAGE1:
            new = re.sub(pattern, repl, new)
        out[new.replace(".KPConv.", ".kpconv.")] = value
    return out


def stage2_names(state: Mapping[str, Any]) -> dict[str, Any]:
    """A PRNet state dict under our `PlaceHead`'s names."""
    out = {}
    for name, value in state.items():
        m = re.match(r"^FC_([1-4])\.(mlp\.weight|batch_norm\.bias)$", name)
        if m:
            part = "linear.weight" if m.group(2) == "mlp.weight" else "bias"
            out[f"projections.{int(m.group(1)) - 1}.{part}"] = value
            continue
        new = name.replace("vlad_layer.FC_1.", "netvlad.assignment.")
        new = new.replace("vlad_layer.FC_2.", "netvlad.reduction.")
        out[new.replace("vlad_layer.cluster_centers", "netvlad.centres")] = value
    return out


def stage_of(state: Mapping[str, Any]) -> int:
    """1 for a KPFCNN state dict, 2 for a PRNet one (else 0)."""
    if any(k.startswith("encoder_blocks.") for k in state):
        return 1
    if any(k.startswith("vlad_layer.") for k in state):
        return 2
    return 0


def strip_data_parallel(state: Mapping[str, Any]) -> dict[str, Any]:
    """Without the `module.` prefix `nn.DataParallel` adds (when every key has it)."""
    if state and all(k.startswith("module.") for k in state):
        return {k[len("module.") :]: v for k, v in state.items()}
    return dict(state)


def neighbor_limits_from(
    table: Any, cfg: AuthorsConfig, source: str | Path, sampler: str = "random"
) -> tuple[int, ...]:
    """Per-level neighbour limits from the official `neighbors_limits.pkl` (a dict keyed
    `<sampler>_<max_in_p>_<dl:.3f>_<r:.3f>`, r = 6·dl on levels with deformable blocks, else
    2.5·dl; max_in_p = `max_val_points`, 9000 for CGiS-Net's evaluation)."""
    if not isinstance(table, dict):
        raise FormatError(source, "pickle", "a dict of neighbour limits", type(table).__name__)
    groups, level = [[]], 0
    for block in cfg.encoder_blocks:
        groups[level].append(block)
        if "strided" in block:
            groups.append([])
            level += 1
    limits = []
    for level, group in enumerate(groups):
        dl = cfg.get("first_subsampling_dl") * 2**level
        radius = cfg.get(
            "deform_radius" if any("deformable" in b for b in group) else "conv_radius"
        )
        key = f"{sampler}_{cfg.get('max_val_points'):d}_{dl:.3f}_{dl * radius:.3f}"
        value = table.get(key)
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
            raise FormatError(
                source, key, "a positive neighbour limit", f"{value!r} (keys: {sorted(table)[:8]})"
            )
        limits.append(int(value))
    return tuple(limits)
