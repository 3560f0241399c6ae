"""Optimiser parameter groups: parameters whose name contains 'offset' get lr × deform_lr_factor."""

from __future__ import annotations

from typing import Any

from torch import nn


def offset_param_groups(
    model: nn.Module, lr: float, deform_lr_factor: float = 0.1
) -> list[dict[str, Any]]:
    """Two groups for `torch.optim.*(groups, ...)`: base parameters at `lr`, offset parameters
    (the offset KPConv weights and offset biases of deformable KPConvs) at `lr·deform_lr_factor`.

    Only parameters with `requires_grad` are included; an empty offset group is omitted.
    """
    base, offsets = [], []
    for name, param in model.named_parameters():
        if not param.requires_grad:
            continue
        (offsets if "offset" in name else base).append(param)
    groups: list[dict[str, Any]] = [{"params": base, "lr": lr, "name": "base"}]
    if offsets:
        groups.append({"params": offsets, "lr": lr * deform_lr_factor, "name": "offsets"})
    return groups
