"""The registry: every method, by one name. Commands, the pipeline and the report use nothing else.

Adding a method is its module (or package, holding its network, describer, checkpoint kind,
presets and training) with a `METHOD` (`methods.method.Method`), plus one line in `METHODS`
below; docs/architecture.md has a worked example.

`load_describer(spec)` turns a command line's `--method` into a describer: the name of a method
that needs no training ("random", "histogram"), a file of a method's own format (a SIFT + BoW
vocabulary `.npz`), or a trained checkpoint, whose `kind` names the method that reads it.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from cgisnet.io.errors import ConfigError, FormatError, MissingInputError
from cgisnet.methods.cgisnet import METHOD as CGISNET
from cgisnet.methods.dh3d import METHOD as DH3D
from cgisnet.methods.histogram import METHOD as HISTOGRAM
from cgisnet.methods.method import Method, PaperRow
from cgisnet.methods.minkloc3d import METHOD as MINKLOC3D
from cgisnet.methods.netvlad import METHOD as NETVLAD
from cgisnet.methods.pointnetvlad import METHOD as POINTNETVLAD
from cgisnet.methods.random import METHOD as RANDOM
from cgisnet.methods.sift_bow import METHOD as SIFT_BOW
from cgisnet.retrieval.describer import Describer

log = logging.getLogger(__name__)

METHODS: dict[str, Method] = {
    m.name: m
    for m in (
        RANDOM,
        HISTOGRAM,
        SIFT_BOW,
        NETVLAD,
        POINTNETVLAD,
        MINKLOC3D,
        DH3D,
        CGISNET,
    )
}
"""Every method by its name, in the order of Table I (baselines, then CGiS-Net)."""

UNTRAINED = tuple(name for name, m in METHODS.items() if m.describer is not None)
"""The methods a `--method` names directly (no checkpoint): "random", "histogram"."""

POINT_METHODS = ("pointnetvlad", "minkloc3d", "dh3d")
"""The point-cloud baselines (`cgisnet train-point --method`)."""


def get_method(name: str) -> Method:
    """The method registered as `name`; an unknown name is a ConfigError listing them."""
    if name not in METHODS:
        raise ConfigError(f"unknown method {name!r}; choose from {', '.join(METHODS)}")
    return METHODS[name]


def method_of_kind(kind: Any, path: str | Path) -> Method:
    """The method whose checkpoints (or files) have this `kind`; else a FormatError naming
    `path`."""
    for method in METHODS.values():
        if kind in method.kinds:
            return method
    kinds = ", ".join(k for m in METHODS.values() for k in m.kinds)
    raise FormatError(path, "kind", f"a checkpoint kind of a method ({kinds})", repr(kind))


def paper_rows() -> tuple[PaperRow, ...]:
    """Every reference row of Table I, in the registry's order."""
    return tuple(row for method in METHODS.values() for row in method.paper_rows)


def is_checkpoint_spec(spec: str | Path) -> bool:
    """Whether a `--method` names a file (rather than a method that needs no training)."""
    return str(spec) not in UNTRAINED


def load_describer(spec: str | Path, device: str = "auto") -> Describer:
    """The describer a `--method` names (see the module docstring), on `device` for networks."""
    text = str(spec)
    if text in UNTRAINED:
        return METHODS[text].describer()
    path = Path(text)
    if not path.exists():
        raise MissingInputError(
            f"method {text!r}: no such checkpoint file (a method is one of "
            f"{', '.join(UNTRAINED)}, a SIFT + BoW vocabulary (.npz) or the path of a "
            "trained checkpoint)"
        )
    describer = _load_file(path, device)
    log.info("loaded %s (%d-d) from %s", describer.name, describer.dim, path)
    return describer


def _load_file(path: Path, device: str) -> Describer:
    for method in METHODS.values():
        if method.file_suffix is not None and path.suffix == method.file_suffix:
            return method.load_file(path, device)
    from cgisnet.models.checkpoint import load_checkpoint
    from cgisnet.models.device import resolve_device

    on = resolve_device(device)
    state = load_checkpoint(path, map_location="cpu")
    return method_of_kind(state.get("kind"), path).load(state, path, on)
