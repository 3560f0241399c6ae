"""Typed readers of the build's artifacts (docs/data-format.md): every step after the build reads
the per-scan records, the tuples, the evaluation ground truth and the stage-1 cloud lists through
these (and the manifest through `io.manifest`, which leads to them).

Each reader checks what it returns and raises a `FormatError` naming the file and the field when a
file does not follow its format, or a `MissingInputError` when a listed file is not there.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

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
        raise FormatError(path, "format", fmt, shown(doc.get("format")))
    return doc


# Checked values: every field a reader returns is of the type it promises, so no later step meets
# a `str(dict)` id, a truncated float frame, a NaN pose or an `int(inf)` OverflowError.


def shown(value: Any, limit: int = 60) -> str:
    """A value as an error message shows it (long ones cut)."""
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit]}… ({len(text)} characters)"


def field_of(entry: Mapping, key: str, path: Path, where: str) -> Any:
    """`entry[key]`; a FormatError naming `where.key` when it is missing."""
    if key not in entry:
        raise FormatError(path, f"{where}.{key}", "present", "missing")
    return entry[key]


def checked_str(value: Any, path: Path, where: str) -> str:
    if not isinstance(value, str):
        raise FormatError(path, where, "a string", shown(value))
    return value


def checked_int(value: Any, path: Path, where: str, minimum: int = 0) -> int:
    """A JSON integer >= minimum (not a bool, a float or a string holding one)."""
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise FormatError(path, where, f"an integer >= {minimum}", shown(value))
    return value


def checked_positive(value: Any, path: Path, where: str) -> float:
    """A finite number > 0 (a radius, a grid)."""
    if not isinstance(value, bool) and isinstance(value, int | float):
        try:
            number = float(value)
        except OverflowError:  # an integer of hundreds of digits
            number = math.inf
        if math.isfinite(number) and number > 0:
            return number
    raise FormatError(path, where, "a finite number > 0", shown(value))


def checked_list(value: Any, path: Path, where: str, what: str = "a list") -> list:
    if not isinstance(value, list):
        raise FormatError(path, where, what, shown(value))
    return value


def checked_array(value: Any, path: Path, where: str, shape: tuple[int, ...]) -> np.ndarray:
    """A float64 array of `shape` from nested lists of finite numbers."""
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError, OverflowError):  # ragged lists
        raw = None
    if raw is None or raw.dtype.kind not in "iuf" or raw.shape != shape:
        raise FormatError(path, where, f"{'x'.join(map(str, shape))} numbers", shown(value))
    array = raw.astype(np.float64)
    if not np.isfinite(array).all():
        raise FormatError(path, where, "finite numbers", shown(value))
    return array


def checked_keyframe(entry: Any, path: Path, where: str, recipe: str | None = None) -> dict:
    """The fields of a keyframe entry (a per-scan record's or the manifest's), checked: frame and
    index >= 0, cloud and recipe strings, finite centroid_world / camera_centre (3) and pose
    (4 x 4), num_points >= 0. Returns them converted (arrays float64). `recipe` is the default
    of a missing recipe (None: it must be there)."""
    if not isinstance(entry, Mapping):
        raise FormatError(path, where, "a keyframe object", shown(entry))

    def get(key: str) -> Any:
        return field_of(entry, key, path, where)

    out: dict[str, Any] = {}
    for key in ("frame", "index", "num_points"):
        out[key] = checked_int(get(key), path, f"{where}.{key}")
    for key, shape in (("centroid_world", (3,)), ("camera_centre", (3,)), ("pose", (4, 4))):
        out[key] = checked_array(get(key), path, f"{where}.{key}", shape)
    out["cloud"] = checked_str(get("cloud"), path, f"{where}.cloud")
    given = get("recipe") if recipe is None else entry.get("recipe", recipe)
    out["recipe"] = checked_str(given, path, f"{where}.recipe")
    return out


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
    clouds = checked_list(
        doc.get("clouds"), path, "clouds", "a list of {id, scan, frame, cloud, num_points}"
    )
    return [_segmentation_cloud(c, path, f"clouds[{n}]") for n, c in enumerate(clouds)]


def _segmentation_cloud(entry: Any, path: Path, where: str) -> SegmentationCloud:
    if not isinstance(entry, Mapping):
        raise FormatError(
            path, where, "an object {id, scan, frame, cloud, num_points}", shown(entry)
        )

    def get(key: str) -> Any:
        return field_of(entry, key, path, where)

    return SegmentationCloud(
        id=checked_str(get("id"), path, f"{where}.id"),
        scan=checked_str(get("scan"), path, f"{where}.scan"),
        frame=checked_int(get("frame"), path, f"{where}.frame"),
        cloud=checked_str(get("cloud"), path, f"{where}.cloud"),
        num_points=checked_int(get("num_points"), path, f"{where}.num_points"),
    )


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
        database = checked_list(doc.get("database"), path, "database", "a list of keyframe ids")
        queries = checked_list(doc.get("queries"), path, "queries", "a list of {id, matches}")
        parsed = [_query_truth(q, path, f"queries[{n}]") for n, q in enumerate(queries)]
        return cls(
            split=checked_str(doc.get("split", ""), path, "split"),
            database_m=checked_positive(doc.get("database_m", 3.0), path, "database_m"),
            success_m=checked_positive(doc.get("success_m", 3.0), path, "success_m"),
            database=tuple(checked_str(d, path, f"database[{k}]") for k, d in enumerate(database)),
            queries=tuple(parsed),
        )


def _query_truth(entry: Any, path: Path, where: str) -> QueryTruth:
    if not isinstance(entry, Mapping) or not isinstance(entry.get("matches"), list):
        raise FormatError(path, where, "an object {id, matches: [id…]}")
    query = checked_str(field_of(entry, "id", path, where), path, f"{where}.id")
    matches = entry["matches"]
    return QueryTruth(
        query, tuple(checked_str(m, path, f"{where}.matches[{k}]") for k, m in enumerate(matches))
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
        order = checked_list(
            doc.get("scan_order", list(scans)), path, "scan_order", "a list of scan ids"
        )
        parsed = {}
        for k, scan in enumerate(order):
            scan = checked_str(scan, path, f"scan_order[{k}]")
            if scan in parsed:
                raise FormatError(path, f"scan_order[{k}]", "each scan once", f"{scan!r} again")
            parsed[scan] = _scan_tuples(scans.get(scan), path, f"scans.{scan}")
        return cls(
            path=path,
            split=checked_str(doc.get("split", ""), path, "split"),
            positive_m=checked_positive(doc.get("positive_m", 2.0), path, "positive_m"),
            negative_m=checked_positive(doc.get("negative_m", 4.0), path, "negative_m"),
            scans=parsed,
        )


def _scan_tuples(entry: Any, path: Path, where: str) -> ScanTuples:
    if not isinstance(entry, Mapping):
        raise FormatError(path, where, "an object")
    frames = checked_list(entry.get("frames", []), path, f"{where}.frames", "a list of frames")
    frames = [checked_int(f, path, f"{where}.frames[{k}]") for k, f in enumerate(frames)]
    pos, neg = entry.get("positives"), entry.get("negatives")
    if not (
        isinstance(pos, list) and isinstance(neg, list) and len(pos) == len(neg) == len(frames)
    ):
        raise FormatError(
            path,
            f"{where}.positives/negatives",
            f"one list per frame ({len(frames)})",
            f"{shown(pos, 20)} / {shown(neg, 20)}",
        )
    lists = []
    for name, per_frame in (("positives", pos), ("negatives", neg)):
        for k, lst in enumerate(per_frame):
            field = f"{where}.{name}[{k}]"
            lst = checked_list(lst, path, field, "a list of keyframe indices")
            lists.append(tuple(checked_int(j, path, field) for j in lst))
    flat = [j for lst in lists for j in lst]
    if flat and max(flat) >= len(frames):
        raise FormatError(
            path,
            f"{where}.positives/negatives",
            f"keyframe indices in [0, {len(frames)})",
            f"{min(flat)}..{max(flat)}",
        )
    return ScanTuples(
        scene=checked_str(entry.get("scene", where.split(".", 1)[-1]), path, f"{where}.scene"),
        frames=tuple(frames),
        positives=tuple(lists[: len(frames)]),
        negatives=tuple(lists[len(frames) :]),
    )
