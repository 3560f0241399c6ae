"""ScanNet's instance annotations: `*.aggregation.json` (segment groups) and `*.segs.json`.

Both are plain JSON as ScanNet ships them:
- aggregation: `{"sceneId", "appId", "segGroups": [{"id", "objectId", "segments", "label"}],
  "segmentsFile"}` — each group is one object instance, `label` its raw category;
- segs: `{"params": {...}, "sceneId", "segIndices": [segment id of each mesh vertex]}`.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cgisnet.io.atomic import atomic_write_text
from cgisnet.io.errors import FormatError
from cgisnet.io.jsonio import read_json

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SegGroup:
    """One annotated object: a set of over-segmentation segments with a raw category label."""

    id: int
    """Group id within the aggregation file."""
    object_id: int
    """Object (instance) id; ScanNet keeps it equal to `id`."""
    segments: list[int] = field(default_factory=list)
    """Segment ids (values of `segIndices`) that make up the object."""
    label: str = ""
    """Raw category, looked up in `scannetv2-labels.combined.tsv`."""


def _int_list(path: Path, field_name: str, value: object) -> list[int]:
    if not isinstance(value, list):
        raise FormatError(path, field_name, "a list of integers", type(value).__name__)
    try:
        arr = np.asarray(value)
    except ValueError as e:
        raise FormatError(path, field_name, "a flat list of integers", str(e)) from e
    if arr.size and (arr.ndim != 1 or not np.issubdtype(arr.dtype, np.integer)):
        raise FormatError(path, field_name, "a flat list of integers", f"dtype {arr.dtype}")
    return arr.astype(np.int64).tolist() if arr.size else []


def read_aggregation(path: str | Path) -> list[SegGroup]:
    """The segment groups of a `*.aggregation.json`, in file order."""
    path = Path(path)
    doc = read_json(path, "a ScanNet aggregation file")
    if not isinstance(doc, dict) or "segGroups" not in doc:
        raise FormatError(path, "segGroups", "a JSON object with key 'segGroups'")
    groups_json = doc["segGroups"]
    if not isinstance(groups_json, list):
        raise FormatError(path, "segGroups", "a list", type(groups_json).__name__)
    groups = []
    for k, g in enumerate(groups_json):
        where = f"segGroups[{k}]"
        if not isinstance(g, dict):
            raise FormatError(path, where, "an object", type(g).__name__)
        for key in ("segments", "label"):
            if key not in g:
                raise FormatError(path, f"{where}.{key}", f"key '{key}'", "missing")
        if not isinstance(g["label"], str):
            raise FormatError(path, f"{where}.label", "a string", type(g["label"]).__name__)
        try:
            gid = int(g.get("id", k))
            oid = int(g.get("objectId", gid))
        except (TypeError, ValueError, OverflowError) as e:  # OverflowError: int(inf)
            raise FormatError(path, f"{where}.id/objectId", "integers", str(e)) from e
        segments = _int_list(path, f"{where}.segments", g["segments"])
        groups.append(SegGroup(id=gid, object_id=oid, segments=segments, label=g["label"]))
    return groups


def write_aggregation(
    path: str | Path, scene_id: str, groups: Sequence[SegGroup], segments_file: str
) -> None:
    """Write a `*.aggregation.json` with ScanNet's keys."""
    doc = {
        "sceneId": scene_id,
        "appId": "cgisnet",
        "segGroups": [
            {
                "id": int(g.id),
                "objectId": int(g.object_id),
                "segments": [int(s) for s in g.segments],
                "label": g.label,
            }
            for g in groups
        ],
        "segmentsFile": segments_file,
    }
    atomic_write_text(path, json.dumps(doc))


def read_segs(path: str | Path) -> np.ndarray:
    """The per-vertex segment ids (int64) of a `*.segs.json`."""
    path = Path(path)
    doc = read_json(path, "a ScanNet segments file")
    if not isinstance(doc, dict) or "segIndices" not in doc:
        raise FormatError(path, "segIndices", "a JSON object with key 'segIndices'")
    return np.asarray(_int_list(path, "segIndices", doc["segIndices"]), np.int64)


def write_segs(
    path: str | Path, scene_id: str, seg_indices: np.ndarray, params: dict | None = None
) -> None:
    """Write a `*.segs.json` (`params`, `sceneId`, `segIndices`)."""
    seg_indices = np.asarray(seg_indices)
    if seg_indices.ndim != 1 or not np.issubdtype(seg_indices.dtype, np.integer):
        raise ValueError(f"seg_indices must be a 1-D integer array, got {seg_indices.dtype}")
    doc = {
        "params": dict(params or {}),
        "sceneId": scene_id,
        "segIndices": seg_indices.astype(np.int64).tolist(),
    }
    atomic_write_text(path, json.dumps(doc))
