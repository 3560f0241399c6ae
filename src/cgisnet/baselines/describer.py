"""The describer contract: anything that turns keyframe clouds into global place descriptors.

Every method the project evaluates (the two references here, CGiS-Net, the learned baselines)
implements `Describer`; extraction, evaluation, `cgisnet query` and `PlaceRecognizer` only ever
talk to this contract. `load_describer(spec)` turns a command-line `--method` into one.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from cgisnet.build.ply import Cloud

log = logging.getLogger(__name__)

BUILTIN_METHODS = ("random", "histogram")


@runtime_checkable
class Describer(Protocol):
    """Clouds → (B, dim) float32 descriptors with unit rows (compared by plain L2)."""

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


def check_descriptors(x: np.ndarray, n: int, dim: int, name: str) -> np.ndarray:
    """`x` as a C-contiguous (n, dim) float32 matrix of finite values, else a clear ValueError."""
    x = np.ascontiguousarray(x, dtype=np.float32)
    if x.shape != (n, dim):
        raise ValueError(f"describer {name!r} returned shape {x.shape}, expected ({n}, {dim})")
    if not np.isfinite(x).all():
        raise ValueError(f"describer {name!r} returned non-finite descriptors")
    return x


def l2_normalise_rows(x: np.ndarray) -> np.ndarray:
    """Rows scaled to unit L2 norm (float64 in, float64 out); zero rows stay zero."""
    norm = np.linalg.norm(x, axis=-1, keepdims=True)
    return np.divide(x, norm, out=np.zeros_like(x), where=norm > 0)


def load_describer(spec: str | Path, device: str = "auto") -> Describer:
    """The describer a `--method` names.

    `"random"`: `RandomDescriptor` (chance level); `"histogram"`: `HistogramDescriptor` (colour +
    geometry histograms, no learning); anything else is the path of a stage-2 checkpoint, loaded by
    `cgisnet.models.cgisnet.load_place_describer(path, device)`.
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
        raise FileNotFoundError(
            f"method {text!r}: no such checkpoint file (a method is one of "
            f"{', '.join(BUILTIN_METHODS)} or the path of a stage-2 checkpoint)"
        )
    try:
        from cgisnet.models.cgisnet import load_place_describer
    except ImportError as exc:
        raise RuntimeError(
            f"stage-2 model not available: cannot load checkpoint {path} "
            f"(cgisnet.models.cgisnet.load_place_describer: {exc})"
        ) from exc
    describer = load_place_describer(path, device)
    log.info("loaded %s (%d-d) from %s", describer.name, describer.dim, path)
    return describer


def is_checkpoint_spec(spec: str | Path) -> bool:
    """Whether a `--method` names a checkpoint file (rather than a built-in method)."""
    return str(spec) not in BUILTIN_METHODS
