"""Typed readers of the build's artifacts (docs/data-format.md): every step after the build reads
the per-scan records, the tuples, the evaluation ground truth and the stage-1 cloud lists through
these (and the manifest through `io.manifest`, which leads to them).

Each reader checks what it returns and raises a `FormatError` naming the file and the field when a
file does not follow its format, or a `MissingInputError` when a listed file is not there.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from cgisnet.io.errors import FormatError
from cgisnet.io.jsonio import read_json

MANIFEST_FORMAT = "cgisnet.build.manifest/1"
RECORD_FORMAT = "cgisnet.build.keyframes/1"
TUPLES_FORMAT = "cgisnet.build.tuples/1"
EVAL_FORMAT = "cgisnet.build.eval/1"
SEGMENTATION_FORMAT = "cgisnet.build.segmentation/1"


def require_format(doc: Any, path: Path, fmt: str) -> dict:
    if not isinstance(doc, dict):
        raise FormatError(path, "top level", "a JSON object", type(doc).__name__)
    if doc.get("format") != fmt:
        raise FormatError(path, "format", fmt, repr(doc.get("format")))
    return doc


@dataclass(frozen=True)
class SegmentationCloud:
    """One cloud stage 1 trains on: a keyframe, or another usable candidate frame."""

    id: str
    scan: str
    frame: int
    cloud: str
    """Relative to the build folder."""
    num_points: int


def segmentation_clouds(doc: Any, path: Path) -> list[SegmentationCloud]:
    doc = require_format(doc, path, SEGMENTATION_FORMAT)
    clouds = doc.get("clouds")
    if not isinstance(clouds, list):
        raise FormatError(path, "clouds", "a list of {id, scan, frame, cloud, num_points}")
    try:
        return [
            SegmentationCloud(str(c["id"]), str(c["scan"]), int(c["frame"]), str(c["cloud"]),
                              int(c["num_points"]))
            for c in clouds
        ]  # fmt: skip
    except (KeyError, TypeError, ValueError) as exc:
        raise FormatError(
            path, "clouds", "entries {id, scan, frame, cloud, num_points}", str(exc)
        ) from None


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
        doc = require_format(doc, path, EVAL_FORMAT)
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
        doc = require_format(doc, path, TUPLES_FORMAT)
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


def read_scan_record(path: str | Path) -> dict:
    """A per-scan record (`scans/<scan>/keyframes.json`), format checked."""
    path = Path(path)
    doc = require_format(read_json(path, "a per-scan record"), path, RECORD_FORMAT)
    if not isinstance(doc.get("keyframes", []), list):
        raise FormatError(path, "keyframes", "a list")
    return doc
