"""The one descriptor loop: keyframes of a build → (N, dim) descriptors, for extraction,
evaluation and training-time validation alike.

Clouds (or, for an image describer, the keyframes' colour images; for a point baseline, its
fixed-size clouds) are read in batches of `batch_size` (one batch in memory at a time) and handed
to the describer with their keys; a describer that works from keys alone (e.g. the stage-2
feature cache) is handed `None` per keyframe. The seconds reported count the describer's work only, not reading the files.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TypeVar

import numpy as np
from tqdm import tqdm

from cgisnet.io.cloud import Cloud, read_cloud_ply
from cgisnet.io.errors import FormatError, MissingInputError
from cgisnet.io.images import read_rgb_image
from cgisnet.io.layout import POINT_KINDS
from cgisnet.io.manifest import Keyframe, Manifest
from cgisnet.io.ply import read_ply, vertex_table
from cgisnet.retrieval.describer import Describer, check_descriptors, describer_input

T = TypeVar("T")


def _read_listed(
    keyframes: Sequence[Keyframe],
    path_of: Callable[[Keyframe], Path],
    read: Callable[[Path], T],
    what: str,
) -> list[T]:
    """`read(path_of(kf))` for each keyframe; a missing file is a FormatError naming the
    keyframe and `what` it is (the manifest lists it), not a skip: leaving a keyframe out would
    change the database and the queries (re-run `cgisnet build`, which redoes such scans)."""
    out = []
    for kf in keyframes:
        path = path_of(kf)
        try:
            out.append(read(path))
        except MissingInputError as exc:
            raise FormatError(
                path,
                "file",
                f"the {what} of keyframe {kf.id} (listed in manifest.json)",
                "missing",
            ) from exc
    return out


def read_clouds(manifest: Manifest, keyframes: Sequence[Keyframe]) -> list[Cloud]:
    """The PLYs of `keyframes` (a missing one is an error: `_read_listed`)."""
    return _read_listed(keyframes, manifest.cloud_path, read_cloud_ply, "cloud")


def read_images(manifest: Manifest, keyframes: Sequence[Keyframe]) -> list[np.ndarray]:
    """The colour images of `keyframes`, (H, W, 3) uint8 RGB. As for clouds, a missing image is
    an error: a build without images cannot be evaluated by an image method."""
    return _read_listed(keyframes, manifest.image_path, read_rgb_image, "colour image")


def read_points_ply(path) -> Cloud:
    """A point baseline's cloud file (`points4096/` x y z; `points8192/` x y z + red green blue)
    as a `Cloud`: rgb zeros when the file has no colour, label zeros when it has no label; a
    NaN or infinite coordinate is a FormatError naming the file."""
    ply = read_ply(path)
    vertex = vertex_table(path, ply, ("x", "y", "z"), finite=("x", "y", "z"))
    names = vertex.dtype.names or ()
    xyz = np.stack([vertex[k] for k in ("x", "y", "z")], axis=1).astype(np.float32)
    rgb = np.zeros((len(xyz), 3), np.uint8)
    if all(k in names for k in ("red", "green", "blue")):
        rgb = np.stack([vertex[k] for k in ("red", "green", "blue")], axis=1).astype(np.uint8)
    label = np.zeros(len(xyz), np.int32)
    if "label" in names:
        label = np.asarray(vertex["label"]).astype(np.int32)
    return Cloud(xyz=xyz, rgb=rgb, label=label)


def read_point_clouds(manifest: Manifest, keyframes: Sequence[Keyframe], kind: str) -> list[Cloud]:
    """The `kind` clouds ("points4096" / "points8192") of `keyframes`. A keyframe without one is
    an error naming it (`Manifest.points_path` says why), as a missing file is."""
    return _read_listed(
        keyframes, lambda kf: manifest.points_path(kf, kind), read_points_ply, f"{kind} cloud"
    )


def read_inputs(
    describer: Describer, manifest: Manifest, keyframes: Sequence[Keyframe]
) -> list[Cloud] | list[np.ndarray] | list[None]:
    """What `describer.describe` is handed for `keyframes` (its `reads`)."""
    reads = describer_input(describer)
    if reads == "clouds":
        return read_clouds(manifest, keyframes)
    if reads == "images":
        return read_images(manifest, keyframes)
    if reads in POINT_KINDS:
        return read_point_clouds(manifest, keyframes, reads)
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
