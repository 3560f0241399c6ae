"""`cgisnet extract`: descriptors of a split's keyframes, saved as one `.npz`, and optionally a
place database of them.

Keyframes come in manifest order (split, scan, keyframe order: the order the protocol's greedy
database walks). Clouds are read from the build's PLYs as stored (camera frame, zero-meaned);
capping or subsampling points is the describer's business. Descriptors are saved as one `.npz`
(`retrieval.descriptor_file`), readable with `np.load(allow_pickle=False)`.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cgisnet.io.errors import OutputExistsError
from cgisnet.io.manifest import Keyframe, Manifest
from cgisnet.retrieval.describe import describe_keyframes
from cgisnet.retrieval.describer import Describer
from cgisnet.retrieval.descriptor_file import save_descriptors
from cgisnet.retrieval.faiss_index import check_factory

log = logging.getLogger(__name__)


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
