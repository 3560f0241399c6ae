"""The one descriptor loop: keyframes of a build → (N, dim) descriptors, for extraction,
evaluation and training-time validation alike.

Clouds (or, for an image describer, the keyframes' colour images) are read in batches of
`batch_size` (one batch in memory at a time) and handed to the describer with their keys; a
describer that works from keys alone (e.g. the stage-2 feature cache) is handed `None` per
keyframe. The seconds reported count the describer's work only, not reading the files.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np
from tqdm import tqdm

from cgisnet.io.cloud import Cloud, read_cloud_ply
from cgisnet.io.errors import FormatError, MissingInputError
from cgisnet.io.images import read_rgb_image
from cgisnet.io.manifest import Keyframe, Manifest
from cgisnet.retrieval.describer import Describer, check_descriptors, describer_input


def read_clouds(manifest: Manifest, keyframes: Sequence[Keyframe]) -> list[Cloud]:
    """The PLYs of `keyframes`. A missing cloud is an error, not a skip: leaving a keyframe out
    would change the database and the queries (re-run `cgisnet build`, which redoes such scans)."""
    clouds = []
    for kf in keyframes:
        path = manifest.cloud_path(kf)
        try:
            clouds.append(read_cloud_ply(path))
        except MissingInputError as exc:
            raise FormatError(
                path, "file", f"the cloud of keyframe {kf.id} (listed in manifest.json)", "missing"
            ) from exc
    return clouds


def read_images(manifest: Manifest, keyframes: Sequence[Keyframe]) -> list[np.ndarray]:
    """The colour images of `keyframes`, (H, W, 3) uint8 RGB. As for clouds, a missing image is
    an error: a build without images cannot be evaluated by an image method."""
    images = []
    for kf in keyframes:
        path = manifest.image_path(kf)
        try:
            images.append(read_rgb_image(path))
        except MissingInputError as exc:
            raise FormatError(
                path, "file", f"the colour image of keyframe {kf.id} (listed in manifest.json)",
                "missing",
            ) from exc  # fmt: skip
    return images


def read_inputs(
    describer: Describer, manifest: Manifest, keyframes: Sequence[Keyframe]
) -> list[Cloud] | list[np.ndarray] | list[None]:
    """What `describer.describe` is handed for `keyframes` (its `reads`)."""
    reads = describer_input(describer)
    if reads == "clouds":
        return read_clouds(manifest, keyframes)
    if reads == "images":
        return read_images(manifest, keyframes)
    return [None] * len(keyframes)


def describe_keyframes(
    describer: Describer,
    manifest: Manifest,
    keyframes: Sequence[Keyframe],
    batch_size: int = 16,
    progress: bool = True,
    desc: str = "describe",
) -> tuple[np.ndarray, float]:
    """(descriptors (N, dim) float32, seconds spent in `describe`) of `keyframes`, in order."""
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    n = len(keyframes)
    out = np.zeros((n, describer.dim), np.float32)
    describe_s = 0.0
    unit = "image" if describer_input(describer) == "images" else "cloud"
    with tqdm(total=n, unit=unit, desc=desc, disable=not progress) as bar:
        for start in range(0, n, batch_size):
            batch = list(keyframes[start : start + batch_size])
            inputs = read_inputs(describer, manifest, batch)
            t0 = time.perf_counter()
            x = describer.describe(inputs, [kf.id for kf in batch])
            describe_s += time.perf_counter() - t0
            out[start : start + len(batch)] = check_descriptors(
                x, len(batch), describer.dim, describer.name
            )
            bar.update(len(batch))
    return out, describe_s
