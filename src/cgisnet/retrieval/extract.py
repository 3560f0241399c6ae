"""`cgisnet extract`: descriptors of a split's keyframes, saved as one `.npz`, and optionally a
place database of them.

Keyframes come in manifest order (split, scan, keyframe order: the order the protocol's greedy
database walks). Clouds are read from the build's PLYs as stored (camera frame, zero-meaned);
capping or subsampling points is the describer's business. Descriptors are saved as one `.npz`
(`keys` unicode, `descriptors` float32, plus the method, its config as JSON, the split and the
time per cloud), readable with `np.load(allow_pickle=False)`.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cgisnet.io.atomic import atomic_open
from cgisnet.io.errors import FormatError, MissingInputError, OutputExistsError
from cgisnet.io.manifest import Keyframe, Manifest
from cgisnet.retrieval.describe import describe_keyframes
from cgisnet.retrieval.describer import Describer
from cgisnet.retrieval.faiss_index import check_factory

log = logging.getLogger(__name__)

DESCRIPTORS_FORMAT = "cgisnet.descriptors/1"


@dataclass(frozen=True)
class Extraction:
    """What `extract_split` made."""

    keys: list[str]
    descriptors: np.ndarray
    seconds_per_cloud: float
    database_size: int | None
    """Places in the saved database (None: no database asked for)."""


def extract_split(
    dataset: str | Path,
    split: str,
    describer: Describer,
    out: str | Path,
    *,
    database: str | Path | None = None,
    all_in_database: bool = False,
    factory: str = "Flat",
    metric: str = "l2",
    batch_size: int = 16,
    method_spec: str = "",
    progress: bool = True,
) -> Extraction:
    """Describe the split's keyframes into `out` (.npz); with `database`, also save a place
    database of the split's evaluation-database keyframes (every keyframe: `all_in_database`)."""
    if database is not None:  # before describing: the save at the end would refuse it
        check_database_target(Path(database))
        check_factory(factory, metric, describer.dim)
    manifest = Manifest.read(dataset)
    keyframes = manifest.require_split(split)
    x, seconds = describe_keyframes(
        describer, manifest, keyframes, batch_size, progress, f"describe {split}"
    )
    per_cloud = seconds / len(x)
    keys = [kf.id for kf in keyframes]
    save_descriptors(
        out,
        keys,
        x,
        method=describer.name,
        split=split,
        seconds_per_cloud=per_cloud,
        config={"describer": describer.config(), "method_spec": method_spec},
    )
    log.info(
        "%s: %d %s keyframes described (%d-d), %.2f ms per cloud",
        describer.name,
        len(x),
        split,
        describer.dim,
        1000 * per_cloud,
    )
    size = None
    if database is not None:
        from cgisnet.retrieval.database import PlaceDatabase

        wanted = None if all_in_database else set(manifest.ground_truth(split).database)
        rows = [i for i, kf in enumerate(keyframes) if wanted is None or kf.id in wanted]
        records = database_records(manifest, [keyframes[i] for i in rows], describer.name)
        db = PlaceDatabase.build(x[rows], records, factory, metric)
        db.save(database)
        size = len(db)
    return Extraction(keys, x, per_cloud, size)


def extraction_line(
    done: Extraction, describer: Describer, split: str, out: Path, database: Path | None
) -> str:
    """One line: method, keyframes, dimension, time per cloud, where the file (and database) went."""
    line = (
        f"{describer.name}: {len(done.keys)} {split} keyframes, {describer.dim}-d, "
        f"{1000 * done.seconds_per_cloud:.2f} ms per cloud -> {out}"
    )
    if done.database_size is not None:
        line += f"; database of {done.database_size} places -> {database}"
    return line


def check_database_target(folder: Path) -> None:
    """Refuse a `--database` folder that saving would refuse to replace: anything there but an
    empty folder or a place database (a user's folder is never deleted, `io.atomic_folder`)."""
    from cgisnet.retrieval.database_files import MANIFEST_NAME

    if not folder.exists() and not folder.is_symlink():
        return
    if folder.is_dir() and ((folder / MANIFEST_NAME).is_file() or not any(folder.iterdir())):
        return
    raise OutputExistsError(
        f"{folder}: exists and is not a place database folder (no {MANIFEST_NAME}); give "
        "--database a new or empty folder, or a database to replace"
    )


def database_records(manifest: Manifest, keyframes: Sequence[Keyframe], method: str) -> list[dict]:
    """Metadata of place-database entries: where each place is and which cloud it came from."""
    return [
        {
            "key": kf.id,
            "scan": kf.scan,
            "scene": kf.scene,
            "frame": kf.frame,
            "split": kf.split,
            "centroid_world": [float(v) for v in kf.centroid_world],
            "pose": kf.pose.tolist(),
            "cloud": manifest.cloud_path(kf).resolve().as_posix(),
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
    with atomic_open(path, "wb") as f:
        np.savez(f, **arrays)
    return path


def load_descriptors(path: str | Path) -> DescriptorFile:
    """Read a `.npz` written by `save_descriptors` (FormatError naming what is wrong)."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
    except FileNotFoundError:
        raise MissingInputError(f"{path}: no such descriptors file") from None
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
