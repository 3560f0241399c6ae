"""Which device a network runs on."""

from __future__ import annotations

import os

import torch

from cgisnet.io.errors import ConfigError


def resolve_device(name: str | torch.device = "auto") -> torch.device:
    """`auto` = CUDA when available (the local rank's GPU under torchrun), else CPU; `cuda`
    without an index = this process's GPU under torchrun."""
    if isinstance(name, torch.device):
        return name
    if name == "auto":
        if torch.cuda.is_available():
            return torch.device("cuda", int(os.environ.get("LOCAL_RANK", 0)))
        return torch.device("cpu")
    try:
        device = torch.device(name)
    except RuntimeError as exc:
        raise ConfigError(f"device {name!r}: expected auto, cpu, cuda or cuda:N ({exc})") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"device {name!r} asked for, but CUDA is not available here")
    if device.type == "cuda" and device.index is None:
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", 0)))
    return device
