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


INPUTS = ("clouds", "images", "points4096", "points8192", "keys")
"""What a describer reads (its `reads` attribute): the keyframe clouds (the default), the
keyframes' colour images ((H, W, 3) uint8 RGB arrays, the image baselines), the point baselines'
fixed-size clouds as `Cloud`s ("points4096": the authors' 4,096-point geometry-only clouds,
camera frame, not zero-meaned, rgb and label zeros; "points8192": indoor DH3D's 8,192-point RGB
clouds, label zeros), or the keys alone."""


@runtime_checkable
class Describer(Protocol):
    """Keyframes → (B, dim) float32 descriptors with unit rows (compared by plain L2).

    What it is handed is its `reads` attribute (`INPUTS`; absent = "clouds"): the keyframe
    clouds, the keyframes' colour images, the 4,096- or 8,192-point baseline clouds, or `None`
    per keyframe for a describer that works from the keys alone (e.g. one reading cached
    features).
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


def describer_input(describer: Describer) -> str:
    """What `describe` is handed: "clouds", "images", "points4096", "points8192" or "keys"
    (`INPUTS`)."""
    reads = getattr(describer, "reads", "clouds")
    if reads not in INPUTS:
        raise ValueError(f"describer {describer.name!r} reads {reads!r}, expected one of {INPUTS}")
    return reads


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
    geometry histograms, no learning); a `.npz` file is a SIFT + BoW vocabulary (`cgisnet
    train-bow`, `cgisnet.baselines.sift_bow.load_sift_bow`); anything else is the path of a trained
    checkpoint (CGiS-Net's stage 2 or the image NetVLAD baseline:
    `cgisnet.models.describer.load_model_describer`), put on `device`.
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
            f"{', '.join(BUILTIN_METHODS)}, a SIFT + BoW vocabulary (.npz) or the path of a "
            "trained checkpoint)"
        )
    if path.suffix == ".npz":
        from cgisnet.baselines.sift_bow import load_sift_bow

        describer = load_sift_bow(path)
        log.info("loaded %s (%d-d) from %s", describer.name, describer.dim, path)
        return describer
    from cgisnet.models.describer import load_model_describer
    from cgisnet.models.device import resolve_device

    describer = load_model_describer(path, resolve_device(device))
    log.info("loaded %s (%d-d) from %s", describer.name, describer.dim, path)
    return describer


def is_checkpoint_spec(spec: str | Path) -> bool:
    """Whether a `--method` names a checkpoint file (rather than a built-in method)."""
    return str(spec) not in BUILTIN_METHODS
