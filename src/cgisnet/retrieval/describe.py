"""The one descriptor loop: keyframes of a build → (N, dim) descriptors, for extraction,
evaluation and training-time validation alike.

Clouds are read in batches of `batch_size` (one batch in memory at a time) and handed to the
describer with their keys; a describer that works from keys alone (`needs_clouds = False`, e.g.
the stage-2 feature cache) is handed no clouds. The seconds reported count the describer's work
only, not reading the PLYs.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np
from tqdm import tqdm

from cgisnet.io.cloud import Cloud, read_cloud_ply
from cgisnet.io.errors import FormatError, MissingInputError
from cgisnet.io.manifest import Keyframe, Manifest
from cgisnet.retrieval.describer import Describer, check_descriptors, needs_clouds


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
    reads = needs_clouds(describer)
    with tqdm(total=n, unit="cloud", desc=desc, disable=not progress) as bar:
        for start in range(0, n, batch_size):
            batch = list(keyframes[start : start + batch_size])
            clouds = read_clouds(manifest, batch) if reads else [None] * len(batch)
            t0 = time.perf_counter()
            x = describer.describe(clouds, [kf.id for kf in batch])
            describe_s += time.perf_counter() - t0
            out[start : start + len(batch)] = check_descriptors(
                x, len(batch), describer.dim, describer.name
            )
            bar.update(len(batch))
    return out, describe_s
