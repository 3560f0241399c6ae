"""SIFT + BoW, the paper's first image baseline, behind the describer contract.

An image's descriptor: its SIFT descriptors (`vocabulary.sift_descriptors`), each assigned to
its nearest word (hard assignment, exact L2 through faiss), then tf-idf over the K words,
t_i = (n_id / n_d) · idf_i (n_id: descriptors of the image on word i, n_d: all its descriptors;
idf fixed by the vocabulary's training images), L2-normalised. Unit vectors compared by L2 rank
as by cosine, the usual BoW score. An image with no keypoint (or whose words all have idf 0, i.e.
every training image holds them) has no tf-idf mass: its row is the zero vector, at distance 1
from every database descriptor (it retrieves nothing in particular), counted in
`images_without_words` and logged as a warning.

The vocabulary is learnt by `cgisnet train-bow` (`vocabulary.learn_vocabulary`) and stored as an
`.npz` (`save_vocabulary`; format `FORMAT`); `load_sift_bow(path)` turns the file back into the
describer (`cgisnet evaluate --method VOCAB.npz`).
"""

from __future__ import annotations

import json
import logging
import lzma
import tokenize
import zipfile
import zlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cgisnet.baselines.normalise import l2_normalise_rows
from cgisnet.baselines.vocabulary import (
    PRESETS,
    SIFT_DIM,
    SiftBowConfig,
    Vocabulary,
    assign_words,
    choose_images,
    inverse_document_frequency,
    learn_vocabulary,
    opencv,
    sift_descriptors,
    word_index,
)
from cgisnet.io.atomic import atomic_open
from cgisnet.io.config import config_from_dict, config_to_dict
from cgisnet.io.errors import ConfigError, FormatError, InputError, MissingInputError

__all__ = [
    "FORMAT",
    "PRESETS",
    "SiftBowConfig",
    "SiftBowDescriptor",
    "Vocabulary",
    "bow_vector",
    "choose_images",
    "learn_vocabulary",
    "load_sift_bow",
    "read_vocabulary",
    "save_vocabulary",
    "sift_descriptors",
]

log = logging.getLogger(__name__)

FORMAT = "cgisnet.sift_bow/1"


def bow_vector(words: np.ndarray, idf: np.ndarray) -> np.ndarray:
    """The (K,) float64 tf-idf vector of an image's word ids, L2-normalised (zero if empty)."""
    counts = np.bincount(np.asarray(words, np.int64), minlength=len(idf)).astype(np.float64)
    n_d = counts.sum()
    if n_d == 0:
        return np.zeros(len(idf), np.float64)
    return l2_normalise_rows(counts / n_d * idf)


class SiftBowDescriptor:
    """Images → L2-normalised tf-idf bags of SIFT words (see the module docstring)."""

    name = "SIFT + BoW"
    reads = "images"

    def __init__(self, vocabulary: Vocabulary, path: str | Path | None = None) -> None:
        opencv()  # fail when the method is loaded, not at its first image
        self.vocabulary = vocabulary
        self.cfg = vocabulary.config
        self.dim = int(vocabulary.config.vocabulary_size)
        self.path = None if path is None else Path(path)
        self.images_without_words = 0
        """Images described so far whose row is zero (no keypoint, or only idf-0 words)."""
        self._index = word_index(vocabulary.centroids)

    def describe(
        self, images: Sequence[np.ndarray], keys: Sequence[str] | None = None
    ) -> np.ndarray:
        out = np.zeros((len(images), self.dim), np.float32)
        for row, image in enumerate(images):  # one image at a time: batching changes nothing
            where = repr(keys[row]) if keys is not None else f"{row}"
            try:
                desc = sift_descriptors(image, self.cfg)
            except InputError as exc:
                raise InputError(f"image {where}: {exc}") from exc
            vector = bow_vector(assign_words(self._index, desc), self.vocabulary.idf)
            if not vector.any():
                self.images_without_words += 1
                log.warning(
                    "SIFT + BoW: image %s has %s: its descriptor is the zero vector",
                    where,
                    "no keypoint" if len(desc) == 0 else "only idf-0 words",
                )
            out[row] = vector
        return out

    def config(self) -> dict:
        """Every setting, the vocabulary's provenance, and the two lines the report shows under
        Table I (`provenance`: how it was obtained; `settings`: the main choices)."""
        v, cfg = self.vocabulary, self.cfg
        return {
            "method": self.name,
            "dim": self.dim,
            **config_to_dict(cfg),
            "vocabulary": {
                "file": None if self.path is None else self.path.as_posix(),
                "n_documents": v.n_documents,
                **v.provenance,
            },
            "provenance": provenance_line(v),
            "settings": {
                "words": cfg.vocabulary_size,
                "descriptor": "RootSIFT" if cfg.root_sift else "SIFT",
                "image": f"{cfg.image_width}x{cfg.image_height} grey"
                if cfg.image_width
                else "own size, grey",
                "weighting": "tf-idf (idf of the training images) + L2",
                "k-means": f"{cfg.kmeans_iterations} iterations (seed {cfg.seed})",
            },
        }


def provenance_line(v: Vocabulary) -> str:
    """How the vocabulary was obtained, in one line (e.g. for the report)."""
    p = v.provenance
    dataset = Path(str(p.get("dataset", "?"))).name
    where = f"{dataset}/{p['split']}" if "split" in p else "images given to learn_vocabulary"
    return (
        f"vocabulary learnt here on {where} ({p.get('images', '?')} images, "
        f"{p.get('descriptors', '?')} SIFT descriptors, {p.get('descriptors_kmeans', '?')} "
        f"to k-means, {float(p.get('seconds', 0)):.0f} s)"
    )


# ---------------------------------------------------------------- the vocabulary file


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


def load_sift_bow(path: str | Path) -> SiftBowDescriptor:
    """The SIFT + BoW describer of a vocabulary file (`load_describer`'s `.npz` case)."""
    return SiftBowDescriptor(read_vocabulary(path), path)
