"""Checkpoints: atomic writes, `weights_only` reads, and the networks' configs inside them.

A checkpoint is a dict of tensors and plain data written by `save_checkpoint` (atomically: temp
file, fsync, rename) and read by `load_checkpoint` with `torch.load(weights_only=True)` — nothing
is unpickled beyond tensors and plain containers. Each network's config travels inside:

- stage 1: `{"model": KPFCNN state_dict, "kpconv_config": {...}, ...}` → `load_kpfcnn`;
- every method's trained network: a `kind` naming the method's checkpoint layout, and what its
  loader reads back (`cgisnet.methods`: each method registers the kinds it reads).

The helpers `require_fields`, `config_from_field`, `built_or_error` and `load_weights` turn what a
loader can find wrong in a checkpoint into a `FormatError` naming the file and the field.

Integrity: torch does not check the CRCs of the zip it writes, so a flipped bit inside a weight
would load silently. `save_checkpoint` therefore stores `digest`, the sha256 of every tensor
(dtype, shape, bytes) and every plain value (type and value) of the checkpoint, and
`load_checkpoint` recomputes it: a mismatch is a `FormatError(path, "digest", …)`. A checkpoint
written before digests existed (no `digest` field) still loads, with a logged warning naming the
file: its contents cannot be checked, but refusing it would strand every older run. The digest is
removed from the dict `load_checkpoint` returns (saving that dict again writes a fresh one).

Every problem with a file — missing, not a file, empty, truncated, not a checkpoint, a config that
does not parse or build, weights that do not fit their config — is a `MissingInputError` or a
`FormatError` naming the file and the field, never a raw torch / zip / pickle error.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import torch

from cgisnet.io.atomic import atomic_open
from cgisnet.io.errors import ConfigError, FormatError, MissingInputError
from cgisnet.models.config import KPConvConfig
from cgisnet.models.segmentation import KPFCNN

CHECKPOINT_FORMAT = 1
DIGEST_FIELD = "digest"

log = logging.getLogger(__name__)
T = TypeVar("T")


def save_checkpoint(path: str | Path, state: dict[str, Any]) -> Path:
    """Write `state` (state dicts, epoch, RNG, config …) with its digest, atomically and flushed
    to disk."""
    path = Path(path)
    content = {k: v for k, v in state.items() if k != DIGEST_FIELD}
    content["format"] = CHECKPOINT_FORMAT
    with atomic_open(path, "wb", fsync=True) as f:
        torch.save({**content, DIGEST_FIELD: state_digest(content)}, f)
    return path


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint with `weights_only=True` and check its digest; a missing, damaged or
    foreign file names itself."""
    path = Path(path)
    if not path.exists():
        raise MissingInputError(f"checkpoint {path} does not exist")
    if not path.is_file():
        raise FormatError(path, "file", "a checkpoint file", "a folder or other non-file")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    # torch raises many types for a damaged zip / pickle (or an unreadable file): all "bad file"
    except Exception as exc:
        raise FormatError(path, "file", "a readable cgisnet checkpoint", short_error(exc)) from exc
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise FormatError(path, "format", f"a cgisnet checkpoint of format {CHECKPOINT_FORMAT}")
    _check_digest(path, state)
    return state


def _check_digest(path: Path, state: dict[str, Any]) -> None:
    """Pop the stored digest from `state` and compare it with the contents' own."""
    stored = state.pop(DIGEST_FIELD, None)
    if stored is None:
        log.warning(
            "%s: no digest (written by an older cgisnet): its contents are not checked", path
        )
        return
    if not isinstance(stored, str):
        raise FormatError(path, DIGEST_FIELD, "a sha256 hex string", type(stored).__name__)
    try:
        digest = state_digest(state)
    except ValueError as exc:  # containers nested past MAX_DEPTH
        raise FormatError(
            path, "contents", f"containers nested at most {MAX_DEPTH} deep", str(exc)
        ) from None
    if digest != stored:
        raise FormatError(
            path,
            DIGEST_FIELD,
            f"sha256 {stored[:16]}… of the stored tensors and data",
            "a different digest (the file is corrupt)",
        )


def state_digest(state: Any) -> str:
    """sha256 of a checkpoint's contents: every tensor's dtype, shape and bytes, every plain
    value's type and value; dict key order does not matter, storage layout (views) neither."""
    h = hashlib.sha256()
    _feed(h, state)
    return h.hexdigest()


MAX_DEPTH = 64
"""The deepest nesting of containers a checkpoint may hold (ours hold 4 or 5)."""


def _feed(h, value: Any, depth: int = 0) -> None:
    """Add `value` to the hash `h`, each item tagged with its kind and length (unambiguous)."""
    if depth > MAX_DEPTH:
        raise ValueError(f"containers nested deeper than {MAX_DEPTH}")
    if isinstance(value, torch.Tensor):
        t = value.detach().cpu().contiguous()
        h.update(f"T{t.dtype}{list(t.shape)}:".encode())
        h.update(memoryview(t.reshape(-1).view(torch.uint8).numpy()))
    elif isinstance(value, dict):
        h.update(f"D{len(value)}:".encode())
        for key in sorted(value, key=repr):
            _feed(h, key, depth + 1)
            _feed(h, value[key], depth + 1)
    elif isinstance(value, list | tuple):  # pickle keeps tuples, but a re-save may not
        h.update(f"L{len(value)}:".encode())
        for item in value:
            _feed(h, item, depth + 1)
    else:
        text = value.hex() if isinstance(value, float) else repr(value)  # hex: exact
        h.update(f"{type(value).__name__}{len(text)}:{text}".encode())


def short_error(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {str(exc)[:300]}"


def config_dict(cfg: Any) -> dict[str, Any]:
    """A config dataclass as plain data (tuples become lists) for checkpoints and JSON."""
    return {
        f.name: list(v) if isinstance(v := getattr(cfg, f.name), tuple) else v
        for f in dataclasses.fields(cfg)
    }


def config_from_field(cls, data: Any, path: str | Path, field: str):
    """A config dataclass from a checkpoint field; a FormatError naming file and field if not."""
    from cgisnet.io.config import config_from_dict

    try:
        return config_from_dict(cls, data, field)
    except ConfigError as exc:
        found = str(exc).removeprefix(f"{field}: ")
        raise FormatError(path, field, f"a {cls.__name__}", found) from exc


def built_or_error(path: str | Path, field: str, make: Callable[[], T]) -> T:
    """`make()`, whose failure means the config stored in `field` cannot build its network."""
    try:
        return make()
    except (ValueError, TypeError, IndexError, RuntimeError) as exc:
        raise FormatError(
            path, field, "a config the network can be built from", short_error(exc)
        ) from exc


def require_fields(
    state: dict[str, Any], path: str | Path, fields: tuple[str, ...], what: str
) -> None:
    for key in fields:
        if key not in state:
            raise FormatError(path, key, f"a {what} checkpoint field", "missing")


def kpconv_config_of(state: dict[str, Any], path: str | Path) -> KPConvConfig:
    """The network config stored in a checkpoint (both stages store one as `kpconv_config`)."""
    require_fields(state, path, ("kpconv_config",), "network")
    return config_from_field(KPConvConfig, state["kpconv_config"], path, "kpconv_config")


def load_kpfcnn(
    path: str | Path, device: str | torch.device = "cpu"
) -> tuple[KPFCNN, KPConvConfig, dict[str, Any]]:
    """The network of a stage-1 checkpoint (in eval mode), its config and the whole checkpoint."""
    state = load_checkpoint(path, map_location=device)
    require_fields(state, path, ("model", "kpconv_config"), "stage-1 (segmentation)")
    cfg = kpconv_config_of(state, path)
    model = built_or_error(path, "kpconv_config", lambda: KPFCNN(cfg))
    load_weights(model, state["model"], path, "model")
    return model.to(device).eval(), cfg, state


def load_weights(
    module: torch.nn.Module,
    state: Any,
    path: str | Path,
    field: str,
    expected: str = "weights matching its config",
) -> None:
    """`module.load_state_dict(state)`; weights that do not fit (shape, keys, type), or that
    hold NaN or infinity, are a FormatError naming the file and the field."""
    for name, value in state.items() if isinstance(state, dict) else ():
        if torch.is_tensor(value) and value.is_floating_point() and not value.isfinite().all():
            raise FormatError(path, f"{field}[{name!r}]", "finite weights", "NaN or infinity")
    try:
        module.load_state_dict(state)
    except (RuntimeError, TypeError, AttributeError, ValueError) as exc:  # shape or key mismatch
        raise FormatError(path, field, expected, str(exc)[:300]) from exc
