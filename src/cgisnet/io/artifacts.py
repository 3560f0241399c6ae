"""Typed readers of the build's artifacts (docs/data-format.md): every step after the build reads
the manifest, the per-scan records, the tuples and the evaluation ground truth through these.

Each reader checks what it returns and raises a `FormatError` naming the file and the field when a
file does not follow its format, or a `MissingInputError` when a listed file is not there.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from cgisnet.io.errors import FormatError, InputError, MissingInputError
from cgisnet.io.jsonio import read_json
from cgisnet.io.layout import BuildLayout

MANIFEST_FORMAT = "cgisnet.build.manifest/1"
RECORD_FORMAT = "cgisnet.build.keyframes/1"
TUPLES_FORMAT = "cgisnet.build.tuples/1"
EVAL_FORMAT = "cgisnet.build.eval/1"


def _require(doc: Any, path: Path, fmt: str) -> dict:
    if not isinstance(doc, dict):
        raise FormatError(path, "top level", "a JSON object", type(doc).__name__)
    if doc.get("format") != fmt:
        raise FormatError(path, "format", fmt, repr(doc.get("format")))
    return doc


@dataclass(frozen=True)
class Keyframe:
    """One keyframe of the manifest: where its cloud is and where the place is."""

    id: str
    """`<scan>/<frame>`."""
    split: str
    scene: str
    scan: str
    frame: int
    index: int
    """Position in its scan's keyframe order."""
    cloud: str
    """The cloud PLY, relative to the build folder (absolute for the release reader)."""
    centroid_world: np.ndarray
    """(3,) float64 world centroid of the cloud: the place position."""
    camera_centre: np.ndarray
    """(3,) float64."""
    pose: np.ndarray
    """(4, 4) float64 camera-to-world."""
    num_points: int
    recipe: str

    @classmethod
    def from_json(cls, entry: Any, path: Path, where: str) -> Keyframe:
        if not isinstance(entry, Mapping):
            raise FormatError(path, where, "a keyframe object", type(entry).__name__)
        try:
            return cls(
                id=str(entry["id"]),
                split=str(entry["split"]),
                scene=str(entry.get("scene", entry["scan"])),
                scan=str(entry["scan"]),
                frame=int(entry["frame"]),
                index=int(entry["index"]),
                cloud=str(entry["cloud"]),
                centroid_world=np.asarray(entry["centroid_world"], np.float64).reshape(3),
                camera_centre=np.asarray(entry["camera_centre"], np.float64).reshape(3),
                pose=np.asarray(entry["pose"], np.float64).reshape(4, 4),
                num_points=int(entry["num_points"]),
                recipe=str(entry.get("recipe", "")),
            )
        except KeyError as exc:
            raise FormatError(path, f"{where}.{exc.args[0]}", "present", "missing") from None
        except (TypeError, ValueError) as exc:
            raise FormatError(path, where, "a keyframe record", str(exc)) from None


@dataclass(frozen=True)
class QueryTruth:
    """One evaluation query and the database entries that count as correct for it."""

    id: str
    matches: tuple[str, ...]


class _JsonArtifact:
    """An artifact read from one JSON file by `from_doc` (which checks it)."""

    what: ClassVar[str]

    @classmethod
    def read(cls, path: str | Path):
        path = Path(path)
        return cls.from_doc(read_json(path, cls.what), path)


@dataclass(frozen=True)
class GroundTruth(_JsonArtifact):
    """`eval/<split>.json`: the database (greedy rule), the queries and their true matches."""

    split: str
    database_m: float
    success_m: float
    database: tuple[str, ...]
    queries: tuple[QueryTruth, ...]

    what: ClassVar[str] = "evaluation ground truth"

    @classmethod
    def from_doc(cls, doc: Any, path: str | Path = "eval.json") -> GroundTruth:
        """From the parsed document (`path` names it in errors)."""
        path = Path(path)
        doc = _require(doc, path, EVAL_FORMAT)
        database, queries = doc.get("database"), doc.get("queries")
        if not isinstance(database, list) or not all(isinstance(d, str) for d in database):
            raise FormatError(path, "database", "a list of keyframe ids")
        if not isinstance(queries, list):
            raise FormatError(path, "queries", "a list of {id, matches}")
        parsed = []
        for n, q in enumerate(queries):
            if not isinstance(q, Mapping) or not isinstance(q.get("matches"), list):
                raise FormatError(path, f"queries[{n}]", "an object {id, matches: [id…]}")
            parsed.append(QueryTruth(str(q["id"]), tuple(str(m) for m in q["matches"])))
        return cls(
            split=str(doc.get("split", "")),
            database_m=float(doc.get("database_m", 3.0)),
            success_m=float(doc.get("success_m", 3.0)),
            database=tuple(database),
            queries=tuple(parsed),
        )


@dataclass(frozen=True)
class ScanTuples:
    """The training pairs of one scan (indices into `frames`)."""

    scene: str
    frames: tuple[int, ...]
    positives: tuple[tuple[int, ...], ...]
    negatives: tuple[tuple[int, ...], ...]


@dataclass(frozen=True)
class PlaceTuples(_JsonArtifact):
    """`tuples/<split>.json`: per scan, positives (< positive_m) and negatives (> negative_m)."""

    path: Path
    split: str
    positive_m: float
    negative_m: float
    scans: dict[str, ScanTuples]
    """In the split's scan order."""

    what: ClassVar[str] = "training tuples"

    @classmethod
    def from_doc(cls, doc: Any, path: str | Path = "tuples.json") -> PlaceTuples:
        """From the parsed document (`path` names it in errors)."""
        path = Path(path)
        doc = _require(doc, path, TUPLES_FORMAT)
        scans = doc.get("scans")
        if not isinstance(scans, Mapping):
            raise FormatError(path, "scans", "an object {scan: {scene, frames, positives, ...}}")
        order = doc.get("scan_order", list(scans))
        parsed = {}
        for scan in order:
            parsed[str(scan)] = _scan_tuples(scans.get(scan), path, f"scans.{scan}")
        return cls(
            path=path,
            split=str(doc.get("split", "")),
            positive_m=float(doc.get("positive_m", 2.0)),
            negative_m=float(doc.get("negative_m", 4.0)),
            scans=parsed,
        )


def _scan_tuples(entry: Any, path: Path, where: str) -> ScanTuples:
    if not isinstance(entry, Mapping):
        raise FormatError(path, where, "an object")
    frames = entry.get("frames", [])
    pos, neg = entry.get("positives"), entry.get("negatives")
    if not (
        isinstance(pos, list) and isinstance(neg, list) and len(pos) == len(neg) == len(frames)
    ):
        raise FormatError(
            path,
            f"{where}.positives/negatives",
            f"one list per frame ({len(frames)})",
            f"{len(pos or [])} / {len(neg or [])}",
        )
    lists = [tuple(int(j) for j in lst) for lst in (*pos, *neg)]
    flat = [j for lst in lists for j in lst]
    if flat and (min(flat) < 0 or max(flat) >= len(frames)):
        raise FormatError(
            path,
            f"{where}.positives/negatives",
            f"keyframe indices in [0, {len(frames)})",
            f"{min(flat)}..{max(flat)}",
        )
    return ScanTuples(
        scene=str(entry.get("scene", where.split(".", 1)[-1])),
        frames=tuple(int(f) for f in frames),
        positives=tuple(lists[: len(frames)]),
        negatives=tuple(lists[len(frames) :]),
    )


@dataclass(frozen=True)
class Manifest:
    """`manifest.json`: every keyframe of every split, and where the other artifacts are."""

    layout: BuildLayout
    doc: dict
    """The parsed document (for the fields not given a property here, e.g. `summary`)."""
    keyframes: tuple[Keyframe, ...]
    dataset_id: str
    """Hash of the manifest's bytes: identifies this build (e.g. in cache fingerprints)."""

    @classmethod
    def read(cls, path: str | Path) -> Manifest:
        """Read the manifest of a build folder (or a `manifest.json` path)."""
        layout = BuildLayout.of(path)
        path = layout.manifest
        if not path.is_file():
            raise MissingInputError(
                f"{path}: no such file (not a `cgisnet build` output folder, or its build has not "
                "finished)"
            )
        data = path.read_bytes()
        doc = _require(read_json(path, "a build manifest"), path, MANIFEST_FORMAT)
        entries = doc.get("keyframes")
        if not isinstance(entries, list):
            raise FormatError(path, "keyframes", "a list of keyframe records")
        keyframes = tuple(
            Keyframe.from_json(e, path, f"keyframes[{n}]") for n, e in enumerate(entries)
        )
        return cls(layout, doc, keyframes, hashlib.sha256(data).hexdigest()[:16])

    @property
    def root(self) -> Path:
        return self.layout.root

    @property
    def grid_m(self) -> float:
        """The grid of the stored clouds (the build's `grid_m`)."""
        return float((self.doc.get("config") or {}).get("grid_m") or 0.04)

    @property
    def splits(self) -> dict[str, list[str]]:
        return {str(k): list(v) for k, v in (self.doc.get("splits") or {}).items()}

    def split_keyframes(self, split: str) -> list[Keyframe]:
        """The keyframes of `split`, in manifest order (may be empty)."""
        return [kf for kf in self.keyframes if kf.split == split]

    def require_split(self, split: str) -> list[Keyframe]:
        """The keyframes of `split`; an InputError when the build has no such split or it is
        empty."""
        if split not in self.splits:
            raise InputError(
                f"{self.layout.manifest}: split {split!r} is not in this build "
                f"(splits: {', '.join(self.splits) or 'none'})"
            )
        mine = self.split_keyframes(split)
        if not mine:
            failed = self.doc.get("summary", {}).get("scans_failed", {})
            raise InputError(
                f"{self.layout.manifest}: split {split!r} has no keyframes"
                + (f" ({len(failed)} scan(s) failed to build)" if failed else "")
            )
        return mine

    def cloud_path(self, keyframe: Keyframe) -> Path:
        return self.layout.resolve(keyframe.cloud)

    def _listed(self, kind: str, split: str) -> Path:
        rel = (self.doc.get(kind) or {}).get(split)
        if rel is None:
            raise FormatError(
                self.layout.manifest, f"{kind}.{split}", f"the {kind} file of {split}"
            )
        return self.layout.resolve(rel)

    def ground_truth(self, split: str) -> GroundTruth:
        return GroundTruth.read(self._listed("eval", split))

    def tuples(self, split: str) -> PlaceTuples:
        return PlaceTuples.read(self._listed("tuples", split))


def read_scan_record(path: str | Path) -> dict:
    """A per-scan record (`scans/<scan>/keyframes.json`), format checked."""
    path = Path(path)
    doc = _require(read_json(path, "a per-scan record"), path, RECORD_FORMAT)
    if not isinstance(doc.get("keyframes", []), list):
        raise FormatError(path, "keyframes", "a list")
    return doc
