"""Descriptors of a split's keyframes, read off a build folder (the work of `cgisnet extract`).

Keyframes come in manifest order (split, scan, keyframe order: the order the protocol's greedy
database walks). Clouds are read from the build's PLYs as stored (camera frame, zero-meaned);
capping or subsampling points is the describer's business. Descriptors are saved as one `.npz`
(`keys` unicode, `descriptors` float32, plus the method, its config as JSON, the split and the
time per cloud), readable with `np.load(allow_pickle=False)`.
"""

from __future__ import annotations

import json
import logging
import os
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from cgisnet.baselines.describer import Describer, check_descriptors
from cgisnet.build.artifacts import read_json
from cgisnet.build.manifest import cloud_path, load_manifest
from cgisnet.build.ply import Cloud, read_cloud_ply
from cgisnet.errors import FormatError

log = logging.getLogger(__name__)

DESCRIPTORS_FORMAT = "cgisnet.descriptors/1"


class DatasetError(ValueError):
    """A build folder does not hold what was asked of it (a manifest, a split, its eval file)."""


@dataclass(frozen=True)
class BuildSplit:
    """The keyframes of one split of a build, with where the build lives."""

    root: Path
    """The build folder (the manifest's folder; cloud paths are relative to it)."""
    manifest: dict
    """The parsed manifest.json."""
    split: str
    """The split's name."""
    keyframes: list[dict]
    """The split's manifest keyframe records, in manifest order."""

    @property
    def keys(self) -> list[str]:
        return [kf["id"] for kf in self.keyframes]


def open_split(dataset: str | Path, split: str) -> BuildSplit:
    """The keyframes of `split` in the build at `dataset` (a folder or its manifest.json)."""
    path = Path(dataset)
    manifest_path = path / "manifest.json" if path.is_dir() or not path.suffix else path
    if not manifest_path.is_file():
        raise DatasetError(
            f"{manifest_path}: no such file (not a `cgisnet build` output folder, "
            "or its build has not finished)"
        )
    manifest = load_manifest(manifest_path)
    keyframes = manifest.get("keyframes")
    if not isinstance(keyframes, list):
        raise FormatError(manifest_path, "keyframes", "a list of keyframe records")
    known = list(manifest.get("splits", {}))
    if split not in known:
        raise DatasetError(
            f"{manifest_path}: split {split!r} is not in this build "
            f"(splits: {', '.join(known) or 'none'})"
        )
    mine = [kf for kf in keyframes if kf.get("split") == split]
    if not mine:
        failed = manifest.get("summary", {}).get("scans_failed", {})
        raise DatasetError(
            f"{manifest_path}: split {split!r} has no keyframes"
            + (f" ({len(failed)} scan(s) failed to build)" if failed else "")
        )
    return BuildSplit(manifest_path.parent, manifest, split, mine)


def eval_ground_truth(build: BuildSplit) -> dict:
    """The builder's `eval/<split>.json` (database ids, queries, thresholds) of the split."""
    rel = build.manifest.get("eval", {}).get(build.split)
    if rel is None:
        raise DatasetError(
            f"{build.root / 'manifest.json'}: no eval file for split {build.split!r}"
        )
    path = build.root / rel
    if not path.is_file():
        raise DatasetError(f"{path}: no such file (listed in manifest.json under eval)")
    truth = read_json(path)
    if not isinstance(truth, dict) or not isinstance(truth.get("database"), list):
        raise FormatError(path, "database", "a list of keyframe ids")
    return truth


def read_clouds(build: BuildSplit, keyframes: Sequence[dict]) -> list[Cloud]:
    """The PLYs of `keyframes`. A missing cloud is an error, not a skip: leaving a keyframe out
    would change the database and the queries (re-run `cgisnet build`, which redoes such scans)."""
    clouds = []
    for kf in keyframes:
        path = cloud_path(build.root, kf)
        try:
            clouds.append(read_cloud_ply(path))
        except FileNotFoundError as exc:
            raise FormatError(
                path,
                "file",
                f"the cloud of keyframe {kf['id']} (listed in manifest.json)",
                "missing",
            ) from exc
    return clouds


def describe_batches(
    describer: Describer,
    build: BuildSplit,
    batch_size: int = 16,
    progress: bool = True,
) -> tuple[np.ndarray, float]:
    """(descriptors (N, dim) float32, seconds spent in `describe`) for the split's keyframes."""
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    n = len(build.keyframes)
    out = np.zeros((n, describer.dim), np.float32)
    describe_s = 0.0
    bar = tqdm(total=n, unit="cloud", desc=f"describe {build.split}", disable=not progress)
    with bar:
        for start in range(0, n, batch_size):  # one batch of clouds in memory at a time
            batch = build.keyframes[start : start + batch_size]
            clouds = read_clouds(build, batch)
            keys = [kf["id"] for kf in batch]
            t0 = time.perf_counter()
            x = describer.describe(clouds, keys)
            describe_s += time.perf_counter() - t0
            out[start : start + len(batch)] = check_descriptors(
                x, len(batch), describer.dim, describer.name
            )
            bar.update(len(batch))
    return out, describe_s


def extract_descriptors(
    manifest_path: str | Path,
    split: str,
    describer: Describer,
    batch_size: int = 16,
    progress: bool = True,
) -> tuple[list[str], np.ndarray, float]:
    """(keys, descriptors (N, dim) float32, seconds per cloud) of the split's keyframes.

    Seconds per cloud count the describer's work only (not reading the PLYs).
    """
    build = open_split(manifest_path, split)
    x, seconds = describe_batches(describer, build, batch_size, progress)
    per_cloud = seconds / len(x)
    log.info(
        "%s: %d %s keyframes described (%d-d), %.2f ms per cloud",
        describer.name,
        len(x),
        split,
        describer.dim,
        1000 * per_cloud,
    )
    return build.keys, x, per_cloud


def database_records(build: BuildSplit, keyframes: Sequence[dict], method: str) -> list[dict]:
    """Metadata of place-database entries: where each place is and which cloud it came from."""
    return [
        {
            "key": kf["id"],
            "scan": kf["scan"],
            "scene": kf.get("scene", kf["scan"]),
            "frame": int(kf["frame"]),
            "split": build.split,
            "centroid_world": [float(v) for v in kf["centroid_world"]],
            "pose": kf.get("pose"),
            "cloud": cloud_path(build.root, kf).resolve().as_posix(),
            "method": method,
        }
        for kf in keyframes
    ]


# ---------------------------------------------------------------- descriptor files


@dataclass(frozen=True)
class DescriptorFile:
    """What `save_descriptors` writes."""

    keys: list[str]
    descriptors: np.ndarray
    method: str
    config: dict
    split: str
    seconds_per_cloud: float


def save_descriptors(
    path: str | Path,
    keys: Sequence[str],
    descriptors: np.ndarray,
    *,
    method: str,
    config: dict | None = None,
    split: str = "",
    seconds_per_cloud: float = 0.0,
) -> Path:
    """Write the `.npz` atomically (temp file in the same folder, then rename); no pickles."""
    path = Path(path)
    x = np.ascontiguousarray(descriptors, np.float32)
    if x.ndim != 2 or len(x) != len(keys):
        raise ValueError(f"{len(keys)} keys but descriptors of shape {x.shape}")
    arrays = {
        "format": np.array(DESCRIPTORS_FORMAT),
        "keys": np.array([str(k) for k in keys], dtype=np.str_).reshape(len(keys)),
        "descriptors": x,
        "method": np.array(str(method)),
        "config": np.array(json.dumps(config or {}, sort_keys=True)),
        "split": np.array(str(split)),
        "seconds_per_cloud": np.array(float(seconds_per_cloud), np.float64),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def load_descriptors(path: str | Path) -> DescriptorFile:
    """Read a `.npz` written by `save_descriptors` (FormatError naming what is wrong)."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
    except FileNotFoundError:
        raise
    except (OSError, ValueError) as exc:
        raise FormatError(path, "file", "a descriptors .npz", str(exc)) from exc
    for name in ("keys", "descriptors"):
        if name not in arrays:
            raise FormatError(path, name, "an array", "absent")
    keys, x = arrays["keys"], arrays["descriptors"]
    if keys.ndim != 1 or keys.dtype.kind != "U":
        raise FormatError(path, "keys", "a 1-d unicode array", f"{keys.dtype} {keys.shape}")
    if x.ndim != 2 or len(x) != len(keys) or x.dtype != np.float32:
        raise FormatError(
            path, "descriptors", f"({len(keys)}, dim) float32", f"{x.dtype} {x.shape}"
        )
    text = str(arrays.get("config", np.array("{}")))
    try:
        config = json.loads(text)
    except json.JSONDecodeError as exc:
        raise FormatError(path, "config", "a JSON object", exc.msg) from exc
    return DescriptorFile(
        keys=[str(k) for k in keys],
        descriptors=x,
        method=str(arrays.get("method", np.array(""))),
        config=config,
        split=str(arrays.get("split", np.array(""))),
        seconds_per_cloud=float(arrays.get("seconds_per_cloud", np.array(0.0))),
    )


def aligned_to(file: DescriptorFile, keys: Sequence[str], path: str | Path) -> np.ndarray:
    """The file's descriptors in the order of `keys`; every key must be in the file."""
    row = {k: i for i, k in enumerate(file.keys)}
    missing = [k for k in keys if k not in row]
    if missing:
        raise FormatError(
            path,
            "keys",
            f"every keyframe of the split ({len(keys)})",
            f"{len(missing)} missing, e.g. {missing[:3]}",
        )
    return file.descriptors[np.array([row[k] for k in keys], np.int64)]
