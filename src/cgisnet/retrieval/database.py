"""`PlaceDatabase`: descriptors in a faiss index, one metadata record per entry, saved as one folder.

This module and `faiss_index` (the factory check, metrics) are the only ones importing faiss. Vocabulary is faiss's: `xb` database
vectors, `xq` queries, `k`, `D, I = db.search(xq, k)`, index factory strings (`"Flat"` exact,
`"IVF1024,PQ32"` / `"HNSW32"` for large maps) and a metric (`"l2"` or `"ip"`) stated and recorded.

Distances: with metric "l2" faiss returns *squared* L2; `search` returns plain (non-squared) L2,
the distance the place loss trains. With metric "ip" it returns inner products (larger = closer).
Ranks are ordered by (distance, entry index), so equal distances list the lower index first.
Where fewer than k entries exist (or an approximate index finds fewer), I is -1 and D is +inf
("l2") or -inf ("ip").

On disk: one folder (layout and checks in `database_files`), replaced atomically on save (the
scheme and its crash recovery are in `atomic_folder`).
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import faiss
import numpy as np

from cgisnet.io.atomic_folder import fsync_path, replace_folder, resolve_folder
from cgisnet.io.errors import FormatError
from cgisnet.io.hashing import file_sha256
from cgisnet.retrieval.database_files import (
    DATABASE_FORMAT,
    INDEX_NAME,
    MANIFEST_NAME,
    METADATA_NAME,
    is_complete,
    metadata_records,
    parse_metadata,
    read_checked,
    read_manifest,
)
from cgisnet.retrieval.faiss_index import METRICS, faiss_reason, set_polysemous_training

log = logging.getLogger(__name__)


def _as_matrix(x: np.ndarray, dim: int | None, name: str) -> np.ndarray:
    x = np.ascontiguousarray(x, dtype=np.float32)
    if x.ndim != 2 or (dim is not None and x.shape[1] != dim):
        want = f"(n, {dim})" if dim is not None else "(n, d)"
        raise ValueError(f"{name} must be a {want} float32 matrix, got shape {x.shape}")
    if not np.isfinite(x).all():
        raise ValueError(f"{name} contains non-finite values")
    return x


class PlaceDatabase:
    """A faiss index plus one JSON-serialisable metadata dict per entry."""

    def __init__(
        self,
        dim: int,
        factory: str = "Flat",
        metric: str = "l2",
        polysemous_training: bool = False,
    ) -> None:
        """An empty database of `dim`-d vectors; `factory` is a faiss index factory string.

        faiss's factory turns on *polysemous* training for PQ codes, which only pays off when
        searching with a Hamming threshold (`polysemous_ht`) and makes training some 20× slower;
        it is off here unless `polysemous_training` asks for it.
        """
        if metric not in METRICS:
            raise ValueError(f"metric must be one of {sorted(METRICS)}, got {metric!r}")
        self.dim = int(dim)
        self.factory = factory
        self.metric = metric
        self.search_parameters = ""
        try:
            self.index = faiss.index_factory(self.dim, factory, METRICS[metric])
        except RuntimeError as exc:
            raise ValueError(f"faiss cannot build index factory {factory!r}: {exc}") from exc
        set_polysemous_training(self.index, polysemous_training)
        self._metadata: list[dict] = []

    @classmethod
    def build(
        cls,
        xb: np.ndarray,
        metadata: Sequence[Mapping] | Mapping[str, Sequence] | None = None,
        factory: str = "Flat",
        metric: str = "l2",
    ) -> PlaceDatabase:
        """A database holding `xb` (N, D) float32 with its metadata (trains the index if needed)."""
        xb = _as_matrix(xb, None, "xb")
        db = cls(xb.shape[1], factory, metric)
        db.add(xb, metadata)
        return db

    def __len__(self) -> int:
        return int(self.index.ntotal)

    @property
    def is_trained(self) -> bool:
        return bool(self.index.is_trained)

    def train_if_needed(self, xtrain: np.ndarray) -> bool:
        """Train the index on `xtrain` if it needs training; True if it trained now."""
        if self.index.is_trained:
            return False
        xtrain = _as_matrix(xtrain, self.dim, "training vectors")
        try:
            self.index.train(xtrain)
        except RuntimeError as exc:
            raise ValueError(
                f"index {self.factory!r} cannot be trained on {len(xtrain)} vectors "
                f"(IVF needs at least its list count, PQ at least 256): {exc}"
            ) from exc
        log.info("trained %s on %d vectors", self.factory, len(xtrain))
        return True

    def add(
        self,
        xb: np.ndarray,
        metadata: Sequence[Mapping] | Mapping[str, Sequence] | None = None,
    ) -> None:
        """Append vectors and their metadata; an untrained index is first trained on `xb`."""
        xb = _as_matrix(xb, self.dim, "xb")
        records = metadata_records(metadata, len(xb))
        if metadata is not None:
            for r in records:  # fail now, not at save time, on what JSON cannot hold
                json.dumps(r, allow_nan=False)
        self.train_if_needed(xb)
        self.index.add(xb)
        self._metadata.extend(records)

    def metadata(self, i: int) -> dict:
        """The metadata dict of entry `i` (a copy)."""
        if not 0 <= int(i) < len(self._metadata):
            raise IndexError(f"entry {i} is outside the database (0..{len(self._metadata) - 1})")
        return dict(self._metadata[int(i)])

    def set_search_parameters(self, parameters: str) -> None:
        """faiss ParameterSpace settings, e.g. "nprobe=16" (IVF) or "efSearch=64" (HNSW)."""
        faiss.ParameterSpace().set_index_parameters(self.index, parameters)
        self.search_parameters = parameters

    def search(self, xq: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(D, I), each (Q, k): distances (plain L2 for "l2", inner product for "ip") and ids.

        Rows are ordered by (distance, index); missing neighbours are I = -1, D = ±inf.
        """
        xq = _as_matrix(xq, self.dim, "xq")
        k = int(k)
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        if len(xq) == 0:
            return np.zeros((0, k), np.float32), np.zeros((0, k), np.int64)
        d, i = self.index.search(xq, k)
        i = i.astype(np.int64)
        missing = i < 0
        if self.metric == "l2":
            d = np.sqrt(np.maximum(d, 0.0))  # faiss gives squared L2 (may round below 0)
            d[missing] = np.inf
            key = d
        else:
            d[missing] = -np.inf
            key = -d
        # Ties: lower index first; missing entries last.
        order = np.lexsort((np.where(missing, np.iinfo(np.int64).max, i), key), axis=1)
        return np.take_along_axis(d, order, 1), np.take_along_axis(i, order, 1)

    # ---------------------------------------------------------------- persistence

    def manifest(self) -> dict:
        return {
            "format": DATABASE_FORMAT,
            "factory": self.factory,
            "metric": self.metric,
            "dim": self.dim,
            "count": len(self),
            "search_parameters": self.search_parameters,
        }

    def save(self, folder: str | Path, _stop_at: str | None = None) -> None:
        """Write the database to `folder`, replacing any earlier one atomically.

        Everything goes to the sibling `.<name>.new/` first, the manifest last; then the old folder
        is renamed away, the new one renamed in, the old one removed (`atomic_folder`). A crash at
        any point leaves either the old or the new database loadable. `_stop_at` is for tests.
        """
        folder = Path(folder)

        def write(tmp: Path, checkpoint) -> None:
            # serialised here and written by Python: faiss's own write takes no path that is not
            # valid UTF-8 (a TypeError), and the bytes are the same
            with open(tmp / INDEX_NAME, "wb") as f:
                f.write(faiss.serialize_index(self.index).tobytes())
            fsync_path(tmp / INDEX_NAME)
            checkpoint()
            lines = [json.dumps(r, sort_keys=True, allow_nan=False) + "\n" for r in self._metadata]
            with open(tmp / METADATA_NAME, "w", encoding="utf-8") as f:
                f.writelines(lines)
                f.flush()
                os.fsync(f.fileno())
            manifest = self.manifest()
            manifest["files"] = {
                name: {"sha256": file_sha256(tmp / name), "bytes": (tmp / name).stat().st_size}
                for name in (INDEX_NAME, METADATA_NAME)
            }
            with open(tmp / MANIFEST_NAME, "w", encoding="utf-8") as f:
                json.dump(manifest, f, sort_keys=True, indent=1)
                f.write("\n")
                f.flush()
                os.fsync(f.fileno())

        replace_folder(folder, write, lambda p: (p / MANIFEST_NAME).is_file(), _stop_at=_stop_at)
        log.info("saved %d entries (%s, %s) to %s", len(self), self.factory, self.metric, folder)

    @classmethod
    def load(cls, folder: str | Path) -> PlaceDatabase:
        """Read a database folder written by `save` (recovering from an interrupted save).

        A missing, truncated, mismatched or corrupt file raises FormatError naming that file.
        A read that fails because a concurrent save swapped the folder is retried.
        """
        for attempt in range(5):
            path = resolve_folder(Path(folder), is_complete)
            try:
                before = _inode(path)
                return cls._load_resolved(path)
            except (OSError, FormatError):
                if attempt == 4 or (before is not None and _inode(path) == before):  # not swapped
                    raise
                log.info("%s was replaced while being read; reading it again", path)
        raise AssertionError("unreachable")

    @classmethod
    def _load_resolved(cls, folder: Path) -> PlaceDatabase:
        manifest_path = folder / MANIFEST_NAME
        manifest = read_manifest(manifest_path)
        data = {
            name: read_checked(folder / name, manifest["files"].get(name), manifest_path)
            for name in (INDEX_NAME, METADATA_NAME)
        }
        index_path = folder / INDEX_NAME
        try:
            index = faiss.deserialize_index(np.frombuffer(data[INDEX_NAME], np.uint8))
        except (RuntimeError, MemoryError) as exc:  # MemoryError: a length field gone huge
            raise FormatError(index_path, "index", "a faiss index", str(exc)[:200]) from exc
        if index.d != manifest["dim"] or index.ntotal != manifest["count"]:
            raise FormatError(
                index_path,
                "dim/count",
                f"dim {manifest['dim']}, count {manifest['count']} (from {MANIFEST_NAME})",
                f"dim {index.d}, count {index.ntotal}",
            )
        if index.metric_type != METRICS[manifest["metric"]]:
            raise FormatError(index_path, "metric", manifest["metric"], str(index.metric_type))
        records = parse_metadata(data[METADATA_NAME], folder / METADATA_NAME, manifest["count"])
        db = cls.__new__(cls)
        db.dim, db.factory, db.metric = manifest["dim"], manifest["factory"], manifest["metric"]
        db.index, db._metadata, db.search_parameters = index, records, ""
        if manifest.get("search_parameters"):
            try:
                db.set_search_parameters(manifest["search_parameters"])
            except RuntimeError as exc:  # faiss: an unknown parameter or a malformed value
                raise FormatError(
                    manifest_path,
                    "search_parameters",
                    f"parameters of a {db.factory} index",
                    faiss_reason(exc),
                ) from exc
        return db


def _inode(path: Path) -> int | None:
    """The folder's inode (it changes when a save swaps the folder), None if it is gone."""
    try:
        return path.stat().st_ino
    except FileNotFoundError:
        return None
