"""Benchmark SIFT + BoW: describing one 640 x 480 keyframe image, and learning a vocabulary.

    .venv/bin/python benchmarks/bench_sift_bow.py [--images 1000] [--image-dir DIR]
        [--describe-images 20] [--repeats 3] [--preset default] [--json out.json]

(b) vocabulary (run first: (a) uses its words): `learn_vocabulary` on `--images` images at the
    preset (default: SIFT at 640 x 480, at most 200 descriptors an image and 200,000 in all to
    faiss k-means into 4,096 words, 20 iterations, then every descriptor assigned for the idf),
    with its SIFT (decoding included), k-means and idf seconds.
(a) describe: `SiftBowDescriptor.describe` on one 640 x 480 image at a time (SIFT + nearest of
    the 4,096 words + tf-idf), best of `--repeats` over `--describe-images` images spread over
    (b)'s, and its parts (the parts take turns with the whole in each repeat).
References measured in the same run: decoding a 640 x 480 JPEG (`read_rgb_image`, the read every
image method pays per keyframe) and the histogram descriptor on a 9,000-point cloud (the
clouds' point cap: the no-learning cloud reference).

Images: the JPEGs of `--image-dir` (default ../shared/data/hololens-office/images, a real indoor
sequence at 540 x 360, resized to 640 x 480 like any keyframe), cycled to reach `--images`, every
second pass mirrored left-right so no two images repeat; seeded procedural images (random
rectangles and ellipses) when the folder is absent. Single thread throughout (OpenCV, faiss,
torch): the project's thread policy.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import cv2
import faiss
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from cgisnet.io.cloud import Cloud
from cgisnet.io.images import read_rgb_image
from cgisnet.methods.histogram import HistogramDescriptor
from cgisnet.methods.sift_bow.config import PRESETS
from cgisnet.methods.sift_bow.describer import SiftBowDescriptor, bow_vector
from cgisnet.methods.sift_bow.vocabulary import (
    assign_words,
    learn_vocabulary,
    sift_descriptors,
    word_index,
)

REPO = Path(__file__).resolve().parents[1]
DEFAULT_IMAGES = REPO.parent / "shared" / "data" / "hololens-office" / "images"
SIZE = (640, 480)


def procedural(seed: int) -> np.ndarray:
    """A 640 x 480 RGB image of random filled rectangles and ellipses (seeded)."""
    rng = np.random.default_rng(seed)
    img = np.full((SIZE[1], SIZE[0], 3), rng.integers(0, 256, 3), np.uint8)
    for _ in range(200):
        colour = tuple(int(v) for v in rng.integers(0, 256, 3))
        x, y = int(rng.integers(0, SIZE[0])), int(rng.integers(0, SIZE[1]))
        a, b = int(rng.integers(5, 100)), int(rng.integers(5, 100))
        if rng.random() < 0.5:
            cv2.rectangle(img, (x, y), (x + a, y + b), colour, -1)
        else:
            cv2.ellipse(img, (x, y), (a // 2, b // 2), float(rng.integers(0, 180)), 0, 360,
                        colour, -1)  # fmt: skip
    return img


def image_source(folder: Path, n: int):
    """(description, a function i -> the i-th (H, W, 3) uint8 RGB image), see the docstring."""
    files = sorted(folder.glob("*.jpg")) if folder.is_dir() else []
    if not files:
        return f"{n} procedural 640x480 images (no JPEGs in {folder})", procedural

    def load(i: int) -> np.ndarray:
        image = read_rgb_image(files[i % len(files)])
        return image[:, ::-1].copy() if (i // len(files)) % 2 else image

    return f"{n} images cycled from {len(files)} JPEGs of {folder} (mirrored on odd passes)", load


def fit(image: np.ndarray) -> np.ndarray:
    """`image` at 640 x 480."""
    if image.shape[:2] == SIZE[::-1]:
        return image
    shrink = image.shape[0] * image.shape[1] > SIZE[0] * SIZE[1]
    return cv2.resize(image, SIZE, interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


def best_per_item(cases: dict, repeats: int) -> dict:
    """{name: best-of-repeats seconds per item} of `cases` {name: (fn, items)}. The cases take
    turns within each repeat, so a load from other processes falls on all of them alike."""
    best = dict.fromkeys(cases, float("inf"))
    for _ in range(repeats):
        for name, (fn, items) in cases.items():
            start = time.perf_counter()
            for item in items:
                fn(item)
            best[name] = min(best[name], (time.perf_counter() - start) / len(items))
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--images", type=int, default=1000, help="images the vocabulary learns from")
    ap.add_argument("--image-dir", type=Path, default=DEFAULT_IMAGES)
    ap.add_argument("--describe-images", type=int, default=20, help="images timed in (a)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--preset", default="default", choices=sorted(PRESETS))
    ap.add_argument("--json", default=None, help="also write the figures to this JSON file")
    args = ap.parse_args()

    cv2.setNumThreads(1)
    faiss.omp_set_num_threads(1)
    torch.set_num_threads(1)
    cfg = PRESETS[args.preset]
    what, load = image_source(args.image_dir, args.images)
    print(
        f"# {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, load "
        f"{os.getloadavg()[0]:.2f}; OpenCV {cv2.__version__}, faiss {faiss.__version__}; "
        f"1 thread; preset {args.preset}: {cfg.image_width}x{cfg.image_height}, "
        f"{cfg.vocabulary_size} words, root_sift {cfg.root_sift}"
    )
    print(f"# images: {what}")

    # (b) the vocabulary ------------------------------------------------------------------
    start = time.perf_counter()
    vocab = learn_vocabulary((load(i) for i in range(args.images)), cfg, progress=False,
                             total=args.images)  # fmt: skip
    total = time.perf_counter() - start
    p = vocab.provenance
    print(
        f"(b) vocabulary of {cfg.vocabulary_size} words from {p['images']} images: {total:.1f} s "
        f"= SIFT (with decoding) {p['seconds_sift']:.1f} s ({p['seconds_sift'] / p['images']:.3f} "
        f"s/image, {p['descriptors'] / p['images']:.0f} descriptors/image) + k-means "
        f"{p['seconds_kmeans']:.1f} s ({p['descriptors_kmeans']:,} descriptors, "
        f"{cfg.kmeans_iterations} iterations) + idf {p['seconds_idf']:.1f} s "
        f"({p['descriptors']:,} descriptors assigned)"
    )

    # (a) one image -----------------------------------------------------------------------
    # Spread over the vocabulary's images; resized as the describer resizes (area averaging
    # when shrinking, bilinear when enlarging), so describing them resizes nothing.
    picks = np.linspace(0, args.images - 1, args.describe_images).round().astype(int)
    images = [fit(load(int(i))) for i in picks]
    describer = SiftBowDescriptor(vocab)
    index = word_index(vocab.centroids)
    descs = [sift_descriptors(im, cfg) for im in images]
    words = [assign_words(index, d) for d in descs]
    rng = np.random.default_rng(0)
    clouds = [Cloud(xyz=rng.normal(0, 0.8, (9000, 3)).astype(np.float32),
                    rgb=rng.integers(0, 256, (9000, 3)).astype(np.uint8),
                    label=np.zeros(9000, np.int32)) for _ in range(args.describe_images)]  # fmt: skip
    histogram = HistogramDescriptor()
    with tempfile.TemporaryDirectory() as tmp:
        jpegs = []
        for n, im in enumerate(images):
            jpegs.append(Path(tmp) / f"{n}.jpg")
            cv2.imwrite(str(jpegs[-1]), im[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 92])
        cases = {
            "SIFT + BoW describe": (lambda im: describer.describe([im]), images),
            "  SIFT (grey, detect, compute)": (lambda im: sift_descriptors(im, cfg), images),
            f"  nearest of {cfg.vocabulary_size} words": (lambda d: assign_words(index, d), descs),
            "  tf-idf + L2": (lambda w: bow_vector(w, vocab.idf), words),
            "ref: decode a 640x480 JPEG": (read_rgb_image, jpegs),
            "ref: histogram, 9,000-point cloud": (lambda c: histogram.describe([c]), clouds),
        }
        best = best_per_item(cases, args.repeats)
    t_describe = best["SIFT + BoW describe"]
    t_decode, t_hist = best["ref: decode a 640x480 JPEG"], best["ref: histogram, 9,000-point cloud"]
    keypoints = np.mean([len(d) for d in descs])
    print(f"(a) describe one 640x480 image ({keypoints:.0f} keypoints on average), best of "
          f"{args.repeats} over {len(images)} images:")  # fmt: skip
    rows = list(best.items())
    print(f"    {'':36} {'ms / item':>12} {'describe / it':>14}")
    for name, seconds in rows:
        print(f"    {name:36} {1000 * seconds:12.2f} {t_describe / seconds:13.1f}x")
    print(f"    describe / decode = {t_describe / t_decode:.1f}x; describe / histogram = "
          f"{t_describe / t_hist:.1f}x")  # fmt: skip
    if args.json:
        report = {
            "images": args.images, "preset": args.preset, "source": what,
            "vocabulary_s": total, "provenance": p, "keypoints_per_image": float(keypoints),
            **{name.strip(): seconds for name, seconds in rows},
        }  # fmt: skip
        with open(args.json, "w") as f:
            json.dump(report, f, indent=1, sort_keys=True)


if __name__ == "__main__":
    main()
