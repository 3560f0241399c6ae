"""The SIFT + BoW vocabulary: SIFT extraction, k-means words, idf (settings: `config`).

The CGiS-Net authors recorded none of their SIFT + BoW settings (docs/baselines.md), so every
choice below is ours and is stated in `SiftBowConfig`. A vocabulary is learnt once, on
training-split images (`cgisnet train-bow`):

1. SIFT (OpenCV's DoG keypoints, 128-d) on each image turned grey and resized (`sift_descriptors`);
   optionally RootSIFT (L1-normalise, square root: Arandjelović & Zisserman 2012);
2. up to `descriptors_per_image` descriptors of each image, then at most `max_descriptors` in
   all, drawn at random (seeded) → k-means (faiss, `kmeans_iterations`, seeded) → the words;
3. every descriptor of every training image assigned to its nearest word (hard assignment,
   exact L2) → n_i, the number of training images holding word i, and N, the number of training
   images with at least one keypoint → idf_i = log(N / n_i). A word no training image holds
   (n_i = 0; rare: k-means leaves no empty cluster on its sample) gets n_i = 1, the rarest a word
   can be measured to be, so idf_i = log N.

The idf is fixed at vocabulary time, so a descriptor depends on its image and the vocabulary
only, never on the database or on the other images of a batch.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from cgisnet.io.errors import ConfigError, InputError
from cgisnet.io.images import read_rgb_image
from cgisnet.methods.sift_bow.config import SIFT_DIM, SiftBowConfig

log = logging.getLogger(__name__)


def opencv() -> Any:
    """The `cv2` module, imported on first use (OpenCV is an optional dependency)."""
    try:
        import cv2
    except ImportError as exc:
        raise ConfigError(
            f"SIFT + BoW needs OpenCV ({exc}): pip install 'cgisnet[baselines]'"
        ) from None
    if not hasattr(cv2, "SIFT_create"):  # OpenCV < 4.4 kept SIFT in the contrib module
        raise ConfigError(
            f"OpenCV {cv2.__version__} has no SIFT_create: pip install 'cgisnet[baselines]'"
        )
    return cv2


def raw_sift(image_rgb: np.ndarray, cfg: SiftBowConfig) -> np.ndarray:
    """OpenCV's SIFT descriptors (N, 128) float32 of an (H, W, 3) uint8 RGB image (N may be 0)."""
    cv2 = opencv()
    image = np.asarray(image_rgb)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8 or 0 in image.shape:
        raise InputError(
            f"SIFT + BoW reads (H, W, 3) uint8 RGB images, got {image.dtype} {image.shape}"
        )
    grey = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)
    size = (cfg.image_width, cfg.image_height)
    if cfg.image_width and grey.shape[::-1] != size:
        # Area averaging when shrinking (no aliasing); bilinear when enlarging.
        shrink = cfg.image_width * cfg.image_height < grey.shape[0] * grey.shape[1]
        grey = cv2.resize(grey, size, interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
    sift = cv2.SIFT_create(
        nfeatures=cfg.max_keypoints,
        nOctaveLayers=cfg.octave_layers,
        contrastThreshold=cfg.contrast_threshold,
        edgeThreshold=cfg.edge_threshold,
        sigma=cfg.sigma,
    )
    _, desc = sift.detectAndCompute(grey, None)
    if desc is None or len(desc) == 0:
        return np.zeros((0, SIFT_DIM), np.float32)
    return np.ascontiguousarray(desc, np.float32)


def root_sift(desc: np.ndarray) -> np.ndarray:
    """RootSIFT of (N, 128) SIFT descriptors: each row L1-normalised, then its square root (so
    rows have unit L2 norm and L2 between them is the Hellinger distance of the SIFT rows)."""
    d = np.asarray(desc, np.float64)
    total = np.abs(d).sum(axis=1, keepdims=True)
    d = np.divide(d, total, out=np.zeros_like(d), where=total > 0)
    return np.sqrt(np.maximum(d, 0.0)).astype(np.float32)


def finish_descriptors(raw: np.ndarray, cfg: SiftBowConfig) -> np.ndarray:
    """Raw SIFT rows as the vocabulary sees them: float32, RootSIFT when `cfg.root_sift`."""
    raw = np.asarray(raw, np.float32)
    return root_sift(raw) if cfg.root_sift else raw


def sift_descriptors(image_rgb: np.ndarray, cfg: SiftBowConfig) -> np.ndarray:
    """The (N, 128) float32 descriptors of an RGB image under `cfg` (SIFT or RootSIFT)."""
    return finish_descriptors(raw_sift(image_rgb, cfg), cfg)


def word_index(centroids: np.ndarray) -> Any:
    """A faiss exact-L2 index over the words, for hard assignment (`assign_words`)."""
    import faiss

    index = faiss.IndexFlatL2(int(centroids.shape[1]))
    index.add(np.ascontiguousarray(centroids, np.float32))
    return index


def assign_words(index: Any, desc: np.ndarray) -> np.ndarray:
    """The nearest word (int64) of each descriptor row."""
    if len(desc) == 0:
        return np.zeros(0, np.int64)
    _, nearest = index.search(np.ascontiguousarray(desc, np.float32), 1)
    return nearest[:, 0].astype(np.int64)


def inverse_document_frequency(document_frequency: np.ndarray, n_documents: int) -> np.ndarray:
    """idf_i = log(N / n_i), n_i = 0 counted as 1 (a word no training image holds: log N)."""
    df = np.maximum(np.asarray(document_frequency, np.float64), 1.0)
    return np.log(float(n_documents) / df)


@dataclass(frozen=True, eq=False)
class Vocabulary:
    """A learnt vocabulary: the words, their training statistics, and where it came from."""

    config: SiftBowConfig
    """The settings it was learnt with (and that its describer uses)."""
    centroids: np.ndarray
    """(K, 128) float32 words."""
    document_frequency: np.ndarray
    """(K,) int64 n_i: training images holding word i."""
    n_documents: int
    """N: training images with at least one keypoint."""
    idf: np.ndarray
    """(K,) float64 `inverse_document_frequency(document_frequency, n_documents)`."""
    provenance: dict
    """Where and how it was learnt (JSON-able): dataset, split, images, descriptors, seconds …"""


def choose_images(n: int, cfg: SiftBowConfig) -> np.ndarray:
    """Which of `n` images (indices, ascending) the vocabulary is learnt from: all of them, or
    `max_images` drawn without replacement, seeded by `cfg.seed`."""
    if cfg.max_images == 0 or n <= cfg.max_images:
        return np.arange(n)
    return np.sort(np.random.default_rng((cfg.seed, 0)).choice(n, cfg.max_images, replace=False))


def _compact(raw: np.ndarray) -> np.ndarray:
    """OpenCV's SIFT values are integers in [0, 255]: kept as uint8 (a quarter of the memory of
    float32) while k-means runs; any other values are kept as they are."""
    small = raw.astype(np.uint8)
    return small if np.array_equal(small, raw) else raw


def learn_vocabulary(
    images: Iterable[np.ndarray | str | Path],
    cfg: SiftBowConfig,
    progress: bool = True,
    total: int | None = None,
    source: dict | None = None,
) -> Vocabulary:
    """Learn a vocabulary from every image given ((H, W, 3) uint8 RGB arrays or image paths; see
    `choose_images` for drawing them from a split) — recipe in the module docstring. `source`
    (e.g. dataset and split) is recorded in the provenance."""
    import faiss

    cv2 = opencv()
    start = time.perf_counter()
    draw = np.random.default_rng((cfg.seed, 1))
    kept: list[np.ndarray | None] = []  # every raw descriptor of each image, for the idf pass
    sample: list[np.ndarray] = []
    for item in tqdm(images, total=total, desc="SIFT", unit="image", disable=not progress):
        image = read_rgb_image(item) if isinstance(item, str | Path) else item
        raw = raw_sift(image, cfg)
        kept.append(_compact(raw))
        take = min(len(raw), cfg.descriptors_per_image)
        rows = np.sort(draw.choice(len(raw), take, replace=False)) if take else []
        sample.append(finish_descriptors(raw[rows], cfg))
    n_images = len(kept)
    found = sum(len(k) for k in kept)
    x = np.concatenate(sample) if sample else np.zeros((0, SIFT_DIM), np.float32)
    del sample
    if len(x) > cfg.max_descriptors:
        x = x[np.sort(draw.choice(len(x), cfg.max_descriptors, replace=False))]
    if len(x) < cfg.vocabulary_size:
        raise InputError(
            f"{n_images} images gave {len(x)} SIFT descriptors for k-means, fewer than "
            f"vocabulary_size {cfg.vocabulary_size}: give more images or fewer words "
            "(--set vocabulary_size=N)"
        )
    features_s = time.perf_counter() - start

    k = cfg.vocabulary_size
    log.info(
        "k-means: %d descriptors of %d images -> %d words, %d iterations",
        len(x),
        n_images,
        k,
        cfg.kmeans_iterations,
    )
    kmeans = faiss.Kmeans(
        SIFT_DIM,
        k,
        niter=cfg.kmeans_iterations,
        seed=cfg.seed,
        verbose=False,
        # Our own seeded draw caps the sample: faiss must neither subsample it nor warn.
        min_points_per_centroid=1,
        max_points_per_centroid=-(-len(x) // k),
    )
    kmeans.train(x)
    centroids = np.ascontiguousarray(kmeans.centroids, np.float32).reshape(k, SIFT_DIM)
    kmeans_s = time.perf_counter() - start - features_s

    index = word_index(centroids)
    df = np.zeros(k, np.int64)
    n_documents = 0
    for n in tqdm(range(n_images), desc="idf", unit="image", disable=not progress):
        raw, kept[n] = kept[n], None  # free each image's descriptors as soon as they are counted
        if len(raw):
            df[np.unique(assign_words(index, finish_descriptors(raw, cfg)))] += 1
            n_documents += 1
    seconds = time.perf_counter() - start
    provenance = {
        **(source or {}),
        "images": n_images,
        "images_without_keypoints": n_images - n_documents,
        "descriptors": int(found),
        "descriptors_kmeans": len(x),
        "words_unseen": int((df == 0).sum()),
        "kmeans_objective": float(kmeans.obj[-1]),
        "seed": cfg.seed,
        "seconds": round(seconds, 3),
        "seconds_sift": round(features_s, 3),
        "seconds_kmeans": round(kmeans_s, 3),
        "seconds_idf": round(seconds - features_s - kmeans_s, 3),
        "opencv": cv2.__version__,
        "faiss": faiss.__version__,
    }
    idf = inverse_document_frequency(df, n_documents)
    return Vocabulary(cfg, centroids, df, n_documents, idf, provenance)
