"""The SIFT + BoW vocabulary file: an uncompressed `.npz` of plain arrays (format `FORMAT`).

Members: `format`, `config` and `provenance` (JSON strings), `centroids` (K, 128) float32,
`document_frequency` (K,) int64, `n_documents`, `idf` (K,) float64. `save_vocabulary` writes it
atomically; `read_vocabulary` checks every member (type, shape, finite values, the idf against
the counts) and names the file and the member of anything wrong, without unpickling anything.
"""

from __future__ import annotations

import json
import lzma
import tokenize
import zipfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from cgisnet.io.atomic import atomic_open
from cgisnet.io.config import config_from_dict, config_to_dict
from cgisnet.io.errors import ConfigError, FormatError, MissingInputError
from cgisnet.methods.sift_bow.config import SIFT_DIM, SiftBowConfig
from cgisnet.methods.sift_bow.vocabulary import Vocabulary, inverse_document_frequency

FORMAT = "cgisnet.sift_bow/1"
"""The `format` member of a vocabulary file (the registry's `kind` of SIFT + BoW)."""


def save_vocabulary(path: str | Path, vocabulary: Vocabulary) -> Path:
    """Write `vocabulary` to `path` as an uncompressed `.npz` (plain arrays, the config and the
    provenance as JSON strings), atomically."""
    v = vocabulary
    arrays = {
        "format": np.array(FORMAT),
        "config": np.array(json.dumps(config_to_dict(v.config), sort_keys=True)),
        "provenance": np.array(json.dumps(v.provenance, sort_keys=True)),
        "centroids": np.ascontiguousarray(v.centroids, np.float32),
        "document_frequency": np.asarray(v.document_frequency, np.int64),
        "n_documents": np.array(v.n_documents, np.int64),
        "idf": np.asarray(v.idf, np.float64),
    }
    with atomic_open(path, "wb", fsync=True) as f:
        np.savez(f, **arrays)
    return Path(path)


# What a damaged archive or member raises (found by fuzzing): a zip error (truncated, bad CRC),
# a damaged header naming a compression, version or encryption zipfile does not support
# (NotImplementedError, RuntimeError), a bad `.npy` header or an object array refused by
# allow_pickle=False (ValueError), a header numpy cannot tokenise, a shape too large to allocate.
_UNREADABLE = (
    ValueError,
    OSError,
    EOFError,
    KeyError,
    NotImplementedError,
    RuntimeError,
    SyntaxError,
    MemoryError,
    tokenize.TokenError,
    zipfile.BadZipFile,
    zlib.error,
    lzma.LZMAError,
)


def _member(npz: Any, path: Path, name: str, expected: str) -> np.ndarray:
    if name not in npz.files:
        raise FormatError(path, name, expected, "missing")
    try:
        return npz[name]
    except _UNREADABLE as exc:
        raise FormatError(path, name, expected, f"unreadable ({exc})") from None


def _text(npz: Any, path: Path, name: str, expected: str) -> str:
    value = _member(npz, path, name, expected)
    if value.ndim != 0 or value.dtype.kind != "U":
        raise FormatError(path, name, expected, f"{value.dtype} array of shape {value.shape}")
    return str(value[()])


def _json_object(npz: Any, path: Path, name: str, expected: str) -> dict:
    text = _text(npz, path, name, expected)
    try:
        doc = json.loads(text)
    except (ValueError, RecursionError) as exc:
        raise FormatError(path, name, expected, f"not JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise FormatError(path, name, expected, type(doc).__name__)
    return doc


def _array(npz: Any, path: Path, name: str, shape: tuple, kind: str, expected: str) -> np.ndarray:
    value = _member(npz, path, name, expected)
    if value.shape != shape or value.dtype.kind not in kind:
        raise FormatError(path, name, expected, f"{value.dtype} array of shape {value.shape}")
    if value.dtype.kind == "f" and not np.isfinite(value).all():
        raise FormatError(path, name, expected, "non-finite values")
    return value


def read_vocabulary(path: str | Path) -> Vocabulary:
    """The vocabulary in `path` (written by `save_vocabulary`), every field checked."""
    path = Path(path)
    if not path.is_file():
        raise MissingInputError(
            f"{path}: no such SIFT + BoW vocabulary (make one with `cgisnet train-bow`)"
        )
    try:
        npz = np.load(path, allow_pickle=False)
    except _UNREADABLE as exc:
        raise FormatError(path, "file", f"a .npz archive ({FORMAT})", str(exc)) from None
    if not isinstance(npz, np.lib.npyio.NpzFile):
        raise FormatError(path, "file", f"a .npz archive ({FORMAT})", "a single .npy array")
    with npz:
        found = _text(npz, path, "format", FORMAT)
        if found != FORMAT:
            raise FormatError(path, "format", FORMAT, repr(found[:60]))
        doc = _json_object(npz, path, "config", "a SiftBowConfig as JSON")
        try:
            cfg = config_from_dict(SiftBowConfig, doc, "config")
        except ConfigError as exc:
            raise FormatError(path, "config", "a valid SiftBowConfig", str(exc)) from None
        provenance = _json_object(npz, path, "provenance", "a JSON object")
        k = cfg.vocabulary_size
        centroids = _array(
            npz, path, "centroids", (k, SIFT_DIM), "f", f"({k}, {SIFT_DIM}) finite floats"
        )
        n = int(_array(npz, path, "n_documents", (), "iu", "an integer >= 1"))
        if n < 1:
            raise FormatError(path, "n_documents", "an integer >= 1", str(n))
        df = _array(npz, path, "document_frequency", (k,), "iu", f"({k},) integers in [0, {n}]")
        if df.size and (df.min() < 0 or df.max() > n):
            raise FormatError(
                path,
                "document_frequency",
                f"integers in [0, {n}]",
                f"values in [{df.min()}, {df.max()}]",
            )
        idf = _array(npz, path, "idf", (k,), "f", f"({k},) finite floats")
        expected_idf = inverse_document_frequency(df, n)
        if not np.allclose(idf, expected_idf, rtol=0, atol=1e-9):
            raise FormatError(
                path, "idf", "log(n_documents / max(document_frequency, 1))", "other values"
            )
    return Vocabulary(
        cfg, centroids.astype(np.float32), df.astype(np.int64), n, expected_idf, provenance
    )
