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
`.npz` (`files.save_vocabulary`; format `files.FORMAT`); `load_sift_bow(path)` turns the file back into the
describer (`cgisnet evaluate --method VOCAB.npz`).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from cgisnet.io.config import config_to_dict
from cgisnet.io.errors import InputError
from cgisnet.methods.normalise import l2_normalise_rows
from cgisnet.methods.sift_bow.files import read_vocabulary
from cgisnet.methods.sift_bow.vocabulary import (
    Vocabulary,
    assign_words,
    opencv,
    sift_descriptors,
    word_index,
)

log = logging.getLogger(__name__)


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


def load_sift_bow(path: str | Path) -> SiftBowDescriptor:
    """The SIFT + BoW describer of a vocabulary file (`load_describer`'s `.npz` case)."""
    return SiftBowDescriptor(read_vocabulary(path), path)
