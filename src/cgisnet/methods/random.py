"""Random descriptors: the chance level every real method must beat.

Each cloud gets a unit vector drawn from a normal distribution (so uniform on the sphere), from a
generator seeded by a stable hash of (seed, key). The descriptor of a keyframe is therefore the
same in every run, batch and order, and independent of the cloud's content — which is the point:
its Recall@K is what a method that knows nothing achieves on the same database and queries.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from cgisnet.io.cloud import Cloud
from cgisnet.io.hashing import key_seed
from cgisnet.methods.method import Method
from cgisnet.methods.normalise import l2_normalise_rows


@dataclass(frozen=True)
class RandomConfig:
    """Random descriptor settings."""

    dim: int = 256
    """Descriptor length (CGiS-Net's is 256)."""
    seed: int = 0
    """Mixed with each key: another seed gives another, equally random, set of descriptors."""

    def __post_init__(self) -> None:
        if self.dim < 1:
            raise ValueError(f"dim must be >= 1, got {self.dim}")


class RandomDescriptor:
    """A unit vector per key, independent of the cloud (see the module docstring)."""

    name = "random"

    def __init__(self, cfg: RandomConfig = RandomConfig()) -> None:
        self.cfg = cfg
        self.dim = cfg.dim

    def describe(self, clouds: Sequence[Cloud], keys: Sequence[str] | None = None) -> np.ndarray:
        if keys is None:
            raise ValueError(
                "the random descriptor needs a key per cloud (e.g. 'scene0000_00/15'): "
                "its value is seeded by the key, not computed from the cloud"
            )
        if len(keys) != len(clouds):
            raise ValueError(f"{len(clouds)} clouds but {len(keys)} keys")
        x = np.zeros((len(keys), self.dim), np.float64)
        for row, key in enumerate(keys):  # one generator per cloud: order and batch do not matter
            x[row] = np.random.default_rng(key_seed(str(key), self.cfg.seed)).standard_normal(
                self.dim
            )
        return l2_normalise_rows(x).astype(np.float32)

    def config(self) -> dict:
        return {"method": self.name, **dataclasses.asdict(self.cfg)}


METHOD = Method(name="random", title="random descriptors (chance)", describer=RandomDescriptor)
"""`--method random`: chance level, no training."""
