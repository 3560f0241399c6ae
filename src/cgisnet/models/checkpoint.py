"""Checkpoints: atomic writes, `weights_only` reads, and the networks' configs inside them.

A checkpoint is a dict of tensors and plain data written by `save_checkpoint` (atomically: temp
file, fsync, rename) and read by `load_checkpoint` with `torch.load(weights_only=True)` — nothing
is unpickled beyond tensors and plain containers. Each network's config travels inside:

- stage 1: `{"model": KPFCNN state_dict, "kpconv_config": {...}, ...}` → `load_kpfcnn`;
- stage 2: `place_checkpoint_fields(...)`: `kind`, `encoder`, `head`, `kpconv_config`,
  `head_config`, `input_config`, `train_encoder`, `method` → `load_cgisnet`.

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

from cgisnet.data.inputs import InputConfig, InputPipeline
from cgisnet.io.atomic import atomic_open
from cgisnet.io.errors import ConfigError, FormatError, MissingInputError
from cgisnet.models.cgisnet import CGiSNet, make_encoder, make_head
from cgisnet.models.config import KPConvConfig
from cgisnet.models.place_head import PlaceHeadConfig
from cgisnet.models.segmentation import KPFCNN

CHECKPOINT_FORMAT = 1
PLACE_CHECKPOINT_KIND = "cgisnet.place/1"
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
        raise FormatError(path, "file", "a readable cgisnet checkpoint", _short(exc)) from exc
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
    if state_digest(state) != stored:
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


def _feed(h, value: Any) -> None:
    """Add `value` to the hash `h`, each item tagged with its kind and length (unambiguous)."""
    if isinstance(value, torch.Tensor):
        t = value.detach().cpu().contiguous()
        h.update(f"T{t.dtype}{list(t.shape)}:".encode())
        h.update(memoryview(t.reshape(-1).view(torch.uint8).numpy()))
    elif isinstance(value, dict):
        h.update(f"D{len(value)}:".encode())
        for key in sorted(value, key=repr):
            _feed(h, key)
            _feed(h, value[key])
    elif isinstance(value, list | tuple):  # pickle keeps tuples, but a re-save may not
        h.update(f"L{len(value)}:".encode())
        for item in value:
            _feed(h, item)
    else:
        text = value.hex() if isinstance(value, float) else repr(value)  # hex: exact
        h.update(f"{type(value).__name__}{len(text)}:{text}".encode())


def _short(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {str(exc)[:300]}"


def config_dict(cfg: Any) -> dict[str, Any]:
    """A config dataclass as plain data (tuples become lists) for checkpoints and JSON."""
    return {
        f.name: list(v) if isinstance(v := getattr(cfg, f.name), tuple) else v
        for f in dataclasses.fields(cfg)
    }


def _config_from(cls, data: Any, path: str | Path, field: str):
    """A config dataclass from a checkpoint field; a FormatError naming file and field if not."""
    from cgisnet.io.config import config_from_dict

    try:
        return config_from_dict(cls, data, field)
    except ConfigError as exc:
        found = str(exc).removeprefix(f"{field}: ")
        raise FormatError(path, field, f"a {cls.__name__}", found) from exc


def _built(path: str | Path, field: str, make: Callable[[], T]) -> T:
    """`make()`, whose failure means the config stored in `field` cannot build its network."""
    try:
        return make()
    except (ValueError, TypeError, IndexError, RuntimeError) as exc:
        raise FormatError(
            path, field, "a config the network can be built from", _short(exc)
        ) from exc


def _require(state: dict[str, Any], path: str | Path, fields: tuple[str, ...], what: str) -> None:
    for key in fields:
        if key not in state:
            raise FormatError(path, key, f"a {what} checkpoint field", "missing")


def kpconv_config_of(state: dict[str, Any], path: str | Path) -> KPConvConfig:
    """The network config stored in a checkpoint (both stages store one as `kpconv_config`)."""
    _require(state, path, ("kpconv_config",), "network")
    return _config_from(KPConvConfig, state["kpconv_config"], path, "kpconv_config")


def load_kpfcnn(
    path: str | Path, device: str | torch.device = "cpu"
) -> tuple[KPFCNN, KPConvConfig, dict[str, Any]]:
    """The network of a stage-1 checkpoint (in eval mode), its config and the whole checkpoint."""
    state = load_checkpoint(path, map_location=device)
    _require(state, path, ("model", "kpconv_config"), "stage-1 (segmentation)")
    cfg = kpconv_config_of(state, path)
    model = _built(path, "kpconv_config", lambda: KPFCNN(cfg))
    _load_state(model, state["model"], path, "model")
    return model.to(device).eval(), cfg, state


def _load_state(module: torch.nn.Module, state: Any, path: str | Path, field: str) -> None:
    try:
        module.load_state_dict(state)
    except (RuntimeError, TypeError, AttributeError, ValueError) as exc:  # shape or key mismatch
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
            source,
            "kind",
            f"a stage-2 (place) checkpoint {PLACE_CHECKPOINT_KIND!r}",
            repr(state.get("kind")),
        )
    _require(
        state,
        source,
        ("encoder", "head", "kpconv_config", "head_config", "input_config"),
        "stage-2",
    )
    kpconv = kpconv_config_of(state, source)
    encoder = _built(source, "kpconv_config", lambda: make_encoder(kpconv))
    _load_state(encoder, state["encoder"], source, "encoder")
    head_cfg = _config_from(PlaceHeadConfig, state["head_config"], source, "head_config")
    head = _built(source, "head_config", lambda: make_head(head_cfg, 0))
    _load_state(head, state["head"], source, "head")
    pipeline = _pipeline_from(state["input_config"], source)
    train_encoder = bool(state.get("train_encoder", False))
    net = _built(source, "head_config", lambda: CGiSNet(encoder, head, train_encoder))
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
    cfg = _config_from(InputConfig, rest, source, field)
    return _built(source, field, lambda: InputPipeline(cfg, float(grids[0]), float(grids[1])))


def load_cgisnet(
    path: str | Path, device: str | torch.device = "cpu"
) -> tuple[CGiSNet, InputPipeline, str]:
    """The network of a stage-2 checkpoint (`best.pt` / `last.pt`) in eval mode on `device`."""
    net, pipeline, name = cgisnet_from_state(load_checkpoint(path, map_location="cpu"), path)
    return net.to(device).eval(), pipeline, name
