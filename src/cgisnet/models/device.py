"""Which device a network runs on."""

from __future__ import annotations

import os

import torch

from cgisnet.io.errors import ConfigError

DEVICE_CHOICES = "auto, cpu, cuda or cuda:N"
"""The devices the project runs on, as an error names them."""


def resolve_device(name: str | torch.device = "auto") -> torch.device:
    """`auto` = CUDA when available (the local rank's GPU under torchrun), else CPU; `cuda`
    without an index = this process's GPU under torchrun. Any other device type torch knows
    (mps, meta, xpu …) is a ConfigError here, not a failure deep inside a run."""
    if isinstance(name, torch.device):
        return _supported(name, str(name))
    if name == "auto":
        if torch.cuda.is_available():
            return torch.device("cuda", int(os.environ.get("LOCAL_RANK", 0)))
        return torch.device("cpu")
    try:
        device = _supported(torch.device(name), name)
    except RuntimeError as exc:
        raise ConfigError(f"device {name!r}: expected {DEVICE_CHOICES} ({exc})") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"device {name!r} asked for, but CUDA is not available here")
    if device.type == "cuda" and device.index is None:
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", 0)))
    return device


def _supported(device: torch.device, name: str) -> torch.device:
    """`device` when its type is one the project runs on (cpu, cuda), else a ConfigError."""
    if device.type not in ("cpu", "cuda"):
        raise ConfigError(f"device {name!r}: expected {DEVICE_CHOICES}")
    return device
