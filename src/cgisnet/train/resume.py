"""Resuming a run of the training loop: the checkpoint checked, compared and restored.

`resume_state` reads `last.pt` and refuses one that is not a checkpoint of this loop (missing or
ill-typed fields: a `FormatError` naming the first) or whose config differs from the run's in
anything but the fields that do not change what an epoch computes (`config_differences`);
`restore` puts its weights, optimiser, scheduler and RNG states back, a part that does not fit
the run being a `FormatError` naming the file and the part.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import torch

from cgisnet.io.errors import CgisnetError, ConfigError, FormatError
from cgisnet.models.checkpoint import kpconv_config_of, load_checkpoint
from cgisnet.train.runtime import set_rng_state


def _flat(data: Any, prefix: str = "") -> dict[str, Any]:
    if not isinstance(data, dict):
        return {prefix[:-1]: data}
    out: dict[str, Any] = {}
    for key, value in data.items():
        out.update(_flat(value, f"{prefix}{key}."))
    return out


def config_differences(old: dict, new: dict, allowed: Iterable[str]) -> list[str]:
    """Dotted config fields that differ between two resolved configs, except `allowed`."""
    a, b, allowed = _flat(old), _flat(new), set(allowed)
    return sorted(k for k in set(a) | set(b) if k not in allowed and a.get(k) != b.get(k))


def resume_state(path: Path, dev, config: dict, resumable: Iterable[str]) -> dict[str, Any]:
    """The checkpoint at `path`, checked to be one this loop can resume with `config`."""
    state = load_checkpoint(path, map_location=dev)
    _check_loop_fields(state, path)
    if "kpconv_config" in state:  # every network's config: checked before a task builds from it
        kpconv_config_of(state, path)
    diff = config_differences(state["config"], config, resumable)
    if diff:
        raise ConfigError(
            f"{path}: cannot resume, the config differs in {', '.join(diff)} "
            "(pass --no-resume to start over, or choose another --out)"
        )
    return state


_MISSING = object()


def _check_loop_fields(state: dict[str, Any], path: Path) -> None:
    """The fields `_save` writes, with their types (a FormatError naming the first wrong one)."""
    for field in ("config", "optimizer", "scheduler", "rng", "best"):
        _check(path, field, state.get(field, _MISSING), lambda v: isinstance(v, dict), "an object")
    _check(
        path,
        "epoch",
        state.get("epoch", _MISSING),
        lambda v: _is_int(v) and v >= 0,
        "an epoch number >= 0",
    )
    best = state["best"]
    _check(
        path,
        "best.epoch",
        best.get("epoch", _MISSING),
        lambda v: v is None or _is_int(v),
        "an epoch number or null",
    )
    _check(
        path,
        "best.value",
        best.get("value", _MISSING),
        lambda v: v is None or (isinstance(v, int | float) and not isinstance(v, bool)),
        "a number or null",
    )
    _check(
        path,
        "rng.torch",
        state["rng"].get("torch", _MISSING),
        lambda v: isinstance(v, torch.Tensor),
        "torch's RNG state (a tensor)",
    )


def _check(path: Path, field: str, value: Any, ok, expected: str) -> None:
    if value is _MISSING or not ok(value):
        found = "missing" if value is _MISSING else f"{type(value).__name__} {value!r:.80}"
        raise FormatError(path, field, expected, found)


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def restore(task: Any, state: dict[str, Any], path: Path) -> None:
    """The weights, optimiser, scheduler and RNG states of `state` into the task and process;
    what does not fit the run (another network, optimiser …) is a FormatError naming the file."""
    parts = (
        (
            "network weights",
            "weights that fit this run's network",
            lambda: task.load_checkpoint_fields(state),
        ),
        (
            "optimizer",
            "the state of this run's optimiser",
            lambda: _load_optimizer(task.optimizer, state["optimizer"]),
        ),
        (
            "scheduler",
            "the state of this run's LR scheduler",
            lambda: task.scheduler.load_state_dict(state["scheduler"]),
        ),
        ("rng", "the RNG states rng_state() captures", lambda: set_rng_state(state["rng"])),
    )
    for field, expected, load in parts:
        try:
            load()
        except CgisnetError:
            raise
        except (KeyError, TypeError, ValueError, RuntimeError, AttributeError, IndexError) as exc:
            found = f"{type(exc).__name__}: {str(exc)[:300]}"
            raise FormatError(path, field, expected, found) from exc


def _load_optimizer(optimizer: torch.optim.Optimizer, state: dict[str, Any]) -> None:
    """`load_state_dict`, then the check torch leaves to the first step: every per-parameter
    buffer (momentum, moments) has its parameter's shape."""
    optimizer.load_state_dict(state)
    for group in optimizer.param_groups:
        for param in group["params"]:
            for name, buf in optimizer.state.get(param, {}).items():
                if isinstance(buf, torch.Tensor) and buf.dim() > 0 and buf.shape != param.shape:
                    raise ValueError(
                        f"{name} of shape {list(buf.shape)} for a parameter of "
                        f"shape {list(param.shape)}"
                    )
