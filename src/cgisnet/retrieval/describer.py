"""The describer contract: anything that turns keyframe clouds into global place descriptors.

Every method the project evaluates (`cgisnet.methods`: CGiS-Net and every baseline) implements
`Describer`; extraction, evaluation, validation, `cgisnet query` and `PlaceRecognizer` only ever
talk to this contract. `cgisnet.methods.registry.load_describer(spec)` turns a command-line
`--method` into one.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import numpy as np

from cgisnet.io.cloud import Cloud
from cgisnet.io.errors import InputError

log = logging.getLogger(__name__)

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
