"""The describer contract: anything that turns keyframe clouds into global place descriptors.

Every method the project evaluates (the references in `baselines`, CGiS-Net in `models.describer`,
the learned baselines) implements `Describer`; extraction, evaluation, validation, `cgisnet query`
and `PlaceRecognizer` only ever talk to this contract. `load_describer(spec)` turns a command-line
`--method` into one.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from cgisnet.io.cloud import Cloud
from cgisnet.io.errors import InputError, MissingInputError

log = logging.getLogger(__name__)

BUILTIN_METHODS = ("random", "histogram")


@runtime_checkable
class Describer(Protocol):
    """Clouds → (B, dim) float32 descriptors with unit rows (compared by plain L2).

    A describer that works from the keys alone (e.g. one reading cached features) sets
    `needs_clouds = False`; it is then given `None` in place of each cloud.
    """

    name: str
    """The method's name as results and reports show it, e.g. "random", "CGiS-Net (default)"."""
    dim: int
    """Descriptor length."""

    def describe(self, clouds: Sequence[Cloud], keys: Sequence[str] | None = None) -> np.ndarray:
        """One descriptor per cloud. `keys` name the clouds (e.g. "scene0000_00/15"); a describer
        whose output depends on a seed per cloud uses them, the others ignore them. The result
        must not depend on how clouds are batched or ordered."""
        ...

    def config(self) -> dict:
        """The resolved configuration, JSON-serialisable (recorded in results.json)."""
        ...


def needs_clouds(describer: Describer) -> bool:
    """Whether `describe` reads the clouds (False: keys are enough)."""
    return bool(getattr(describer, "needs_clouds", True))


def check_descriptors(x: np.ndarray, n: int, dim: int, name: str) -> np.ndarray:
    """`x` as a C-contiguous (n, dim) float32 matrix of finite values, else a clear error."""
    x = np.ascontiguousarray(x, dtype=np.float32)
    if x.shape != (n, dim):
        raise ValueError(f"describer {name!r} returned shape {x.shape}, expected ({n}, {dim})")
    if not np.isfinite(x).all():
        raise InputError(f"describer {name!r} returned non-finite descriptors")
    return x


def load_describer(spec: str | Path, device: str = "auto") -> Describer:
    """The describer a `--method` names.

    `"random"`: `RandomDescriptor` (chance level); `"histogram"`: `HistogramDescriptor` (colour +
    geometry histograms, no learning); anything else is the path of a stage-2 checkpoint
    (`cgisnet.models.describer.load_place_describer`), put on `device`.
    """
    text = str(spec)
    if text == "random":
        from cgisnet.baselines.random_descriptor import RandomDescriptor

        return RandomDescriptor()
    if text == "histogram":
        from cgisnet.baselines.histogram import HistogramDescriptor

        return HistogramDescriptor()
    path = Path(text)
    if not path.exists():
        raise MissingInputError(
            f"method {text!r}: no such checkpoint file (a method is one of "
            f"{', '.join(BUILTIN_METHODS)} or the path of a stage-2 checkpoint)"
        )
    from cgisnet.models.describer import load_place_describer
    from cgisnet.models.device import resolve_device

    describer = load_place_describer(path, resolve_device(device))
    log.info("loaded %s (%d-d) from %s", describer.name, describer.dim, path)
    return describer


def is_checkpoint_spec(spec: str | Path) -> bool:
    """Whether a `--method` names a checkpoint file (rather than a built-in method)."""
    return str(spec) not in BUILTIN_METHODS
