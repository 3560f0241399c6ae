"""`PlaceRecognizer`: a describer and a saved place database — "which known place is this?".

    rec = PlaceRecognizer.from_paths("histogram", "map/database")
    matches = rec.query([read_cloud_ply("frame.ply")], k=5)[0]
    best = matches[0]            # Match(rank=1, distance=..., index=..., metadata={key, scan, ...})

The database must hold descriptors of the same method (its entries record the method's name and
the index records the dimension; a mismatch is refused rather than answered with nonsense).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cgisnet.io.cloud import Cloud
from cgisnet.io.errors import InputError, MissingInputError
from cgisnet.methods.registry import load_describer
from cgisnet.retrieval.database import PlaceDatabase
from cgisnet.retrieval.describer import Describer, check_descriptors

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Match:
    """One retrieved place."""

    rank: int
    """1 = best."""
    distance: float
    """Descriptor distance (plain L2 for an "l2" database, inner product for "ip")."""
    index: int
    """Entry number in the database."""
    metadata: dict = field(default_factory=dict)
    """The entry's metadata (key, scan, scene, frame, centroid_world, cloud, ... as saved)."""


def open_database(folder: str | Path) -> PlaceDatabase:
    """`PlaceDatabase.load` (which first recovers a save a crash interrupted), with a plain message
    when there is no database there at all."""
    try:
        return PlaceDatabase.load(Path(folder))
    except FileNotFoundError:
        raise MissingInputError(
            f"place database folder {folder} does not exist "
            "(make one with `cgisnet extract ... --database DIR`)"
        ) from None


def check_compatible(describer: Describer, database: PlaceDatabase) -> None:
    """Refuse a describer whose descriptors cannot be compared with the database's."""
    if database.dim != describer.dim:
        raise InputError(
            f"the database holds {database.dim}-d descriptors but {describer.name!r} makes "
            f"{describer.dim}-d ones"
        )
    made_by = database.metadata(0).get("method") if len(database) else None  # set by extract
    if made_by is not None and made_by != describer.name:
        raise InputError(
            f"the database was made with method {made_by!r}, not {describer.name!r}: "
            "their descriptors are not comparable"
        )


class PlaceRecognizer:
    """Describe clouds and look them up in a place database."""

    def __init__(self, describer: Describer, database: PlaceDatabase) -> None:
        check_compatible(describer, database)
        self.describer = describer
        self.database = database

    @classmethod
    def from_paths(
        cls, method_spec: str | Path, database_dir: str | Path, device: str = "auto"
    ) -> PlaceRecognizer:
        """A recognizer from a `--method` spec and a database folder saved by `PlaceDatabase`."""
        database = open_database(database_dir)
        return cls(load_describer(method_spec, device), database)

    def describe(self, clouds: Sequence[Cloud], keys: Sequence[str] | None = None) -> np.ndarray:
        """(B, dim) float32 descriptors of `clouds` (`keys` as the describer wants them)."""
        x = self.describer.describe(list(clouds), None if keys is None else list(keys))
        return check_descriptors(x, len(clouds), self.describer.dim, self.describer.name)

    def query(
        self, clouds: Sequence[Cloud], k: int = 5, keys: Sequence[str] | None = None
    ) -> list[list[Match]]:
        """The top-k places of each cloud, best first (fewer where the database is smaller)."""
        return self.query_descriptors(self.describe(clouds, keys), k)

    def query_descriptors(self, xq: np.ndarray, k: int = 5) -> list[list[Match]]:
        """The top-k places of each descriptor row."""
        if len(self.database) == 0:
            raise InputError("the place database is empty")
        dist, ids = self.database.search(xq, k)
        out = []
        for drow, irow in zip(dist, ids, strict=True):
            out.append(
                [
                    Match(
                        rank=r + 1,
                        distance=float(d),
                        index=int(i),
                        metadata=self.database.metadata(i),
                    )
                    for r, (d, i) in enumerate(zip(drow, irow, strict=True))
                    if i >= 0
                ]
            )
        return out
