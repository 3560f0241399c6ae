"""The per-scan record of a build (`scans/<scan>/keyframes.json`): read and every field checked.

The split-level steps and the manifest are made from these records, so each field they read is
checked here, a wrong one being a `FormatError` naming the file and the field.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from cgisnet.io.artifacts import (
    RECORD_FORMAT,
    checked_int,
    checked_keyframe,
    checked_list,
    checked_positive,
    checked_str,
    field_of,
    require_format,
    shown,
)
from cgisnet.io.errors import FormatError
from cgisnet.io.jsonio import read_json
from cgisnet.io.layout import POINT_KINDS


def read_scan_record(path: str | Path) -> dict:
    """A per-scan record (`scans/<scan>/keyframes.json`), format checked, with every field the
    split-level steps and the manifest are made from checked (`check_scan_record`)."""
    path = Path(path)
    doc = require_format(read_json(path, "a per-scan record"), path, RECORD_FORMAT)
    check_scan_record(doc, path)
    return doc


def check_scan_record(doc: dict, path: Path) -> None:
    """The fields `finish_build` reads: scan / scene / status strings, error a string or null,
    has_labels a bool, keyframes (`checked_keyframe`, and the optional colour image: `image` a
    string or null, `image_bytes` and `image_detail` when given; likewise the point baselines'
    clouds `points4096` / `points8192`), the other stored frames ({frame, cloud, num_points}),
    candidates a list, skipped {reason: count}, images_unreadable, points4096_refused and
    points4096_padded counts. Absent ones take their defaults."""
    for key in ("scan", "scene", "status"):
        if key in doc:
            checked_str(doc[key], path, key)
    if doc.get("error") is not None:
        checked_str(doc["error"], path, "error")
    if not isinstance(doc.get("has_labels", False), bool):
        raise FormatError(path, "has_labels", "true or false", shown(doc["has_labels"]))
    keyframes = checked_list(doc.get("keyframes", []), path, "keyframes")
    for n, entry in enumerate(keyframes):
        checked_keyframe(entry, path, f"keyframes[{n}]")
        _check_keyframe_image(entry, path, f"keyframes[{n}]")
        _check_keyframe_points(entry, path, f"keyframes[{n}]")
    for n, entry in enumerate(checked_list(doc.get("frames", []), path, "frames")):
        where = f"frames[{n}]"
        if not isinstance(entry, Mapping):
            raise FormatError(path, where, "an object {frame, cloud, num_points}", shown(entry))
        checked_int(field_of(entry, "frame", path, where), path, f"{where}.frame")
        checked_str(field_of(entry, "cloud", path, where), path, f"{where}.cloud")
        checked_int(field_of(entry, "num_points", path, where), path, f"{where}.num_points")
    checked_list(doc.get("candidates", []), path, "candidates")
    skipped = doc.get("skipped", {})
    if not isinstance(skipped, Mapping):
        raise FormatError(path, "skipped", "an object {reason: count}", shown(skipped))
    for reason, count in skipped.items():
        checked_int(count, path, f"skipped.{reason}")
    checked_int(doc.get("images_unreadable", 0), path, "images_unreadable")
    checked_int(doc.get("points4096_refused", 0), path, "points4096_refused")
    checked_int(doc.get("points4096_padded", 0), path, "points4096_padded")


def _check_keyframe_image(entry: Mapping, path: Path, where: str) -> None:
    """A record keyframe's image fields: `image` a path or null (absent: none), `image_bytes` a
    size, `image_detail` why there is no image."""
    if entry.get("image") is not None:
        checked_str(entry["image"], path, f"{where}.image")
    if "image_bytes" in entry:
        checked_int(entry["image_bytes"], path, f"{where}.image_bytes")
    if "image_detail" in entry:
        checked_str(entry["image_detail"], path, f"{where}.image_detail")


def _check_keyframe_points(entry: Mapping, path: Path, where: str) -> None:
    """A record keyframe's point-baseline fields, per kind (`layout.POINT_KINDS`): the path a
    string or null (absent: none), `<kind>_bytes` a size, `<kind>_detail` why there is none,
    `<kind>_grid_m` the grid the cloud was made with, `<kind>_padded` the (>= 1) distinct points
    of a cloud padded with duplicates."""
    for kind in POINT_KINDS:
        if entry.get(kind) is not None:
            checked_str(entry[kind], path, f"{where}.{kind}")
        if f"{kind}_bytes" in entry:
            checked_int(entry[f"{kind}_bytes"], path, f"{where}.{kind}_bytes")
        if f"{kind}_detail" in entry:
            checked_str(entry[f"{kind}_detail"], path, f"{where}.{kind}_detail")
        if f"{kind}_grid_m" in entry:
            checked_positive(entry[f"{kind}_grid_m"], path, f"{where}.{kind}_grid_m")
        if f"{kind}_padded" in entry:
            checked_int(entry[f"{kind}_padded"], path, f"{where}.{kind}_padded", minimum=1)
