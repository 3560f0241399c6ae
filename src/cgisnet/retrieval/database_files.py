"""The on-disk layout of a place database folder, and its checks (no faiss here).

    database.json     manifest: format, factory, metric, dim, count, search_parameters,
                      sha256 + size of the two files below (written last = the folder is complete)
    index.faiss       faiss.write_index of the index
    metadata.jsonl    one JSON object per entry, entry order (no pickles)

Every problem found on load is a FormatError naming the file and what was expected there.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from cgisnet.io.errors import FormatError, MissingInputError
from cgisnet.io.files import check_regular, read_regular_bytes
from cgisnet.io.jsonio import JSON_LIMITS, read_json, to_jsonable

DATABASE_FORMAT = "cgisnet.place_database/1"
MANIFEST_NAME = "database.json"
INDEX_NAME = "index.faiss"
METADATA_NAME = "metadata.jsonl"
METRIC_NAMES = ("ip", "l2")


def metadata_records(
    metadata: Sequence[Mapping] | Mapping[str, Sequence] | None, n: int
) -> list[dict]:
    """Metadata as a list of n plain dicts (from a list of dicts or from columns)."""
    if metadata is None:
        return [{} for _ in range(n)]
    if isinstance(metadata, Mapping):
        columns = {str(k): to_jsonable(v) for k, v in metadata.items()}
        lengths = {k: len(v) for k, v in columns.items()}
        if any(length != n for length in lengths.values()):
            raise ValueError(f"metadata columns must have {n} entries each, got {lengths}")
        return [{k: columns[k][i] for k in columns} for i in range(n)]
    records = [to_jsonable(dict(m)) for m in metadata]
    if len(records) != n:
        raise ValueError(f"{n} descriptors but {len(records)} metadata records")
    return records


def is_complete(folder: Path) -> bool:
    """A folder is complete when its manifest parses and every file matches its checksum."""
    try:
        manifest = read_manifest(folder / MANIFEST_NAME)
        for name in (INDEX_NAME, METADATA_NAME):
            read_checked(folder / name, manifest["files"].get(name), folder / MANIFEST_NAME)
    except (OSError, FormatError):
        return False
    return True


def read_manifest(path: Path) -> dict:
    """The parsed `database.json`, with its format and field types checked."""
    try:
        manifest = read_json(path, "a place-database manifest")
    except OSError as exc:  # missing, or the "folder" is a file
        raise FormatError(path, "file", "a place-database manifest", str(exc)) from exc
    if not isinstance(manifest, dict) or manifest.get("format") != DATABASE_FORMAT:
        found = manifest.get("format") if isinstance(manifest, dict) else type(manifest).__name__
        raise FormatError(path, "format", DATABASE_FORMAT, repr(found))
    expected = {"factory": str, "metric": str, "dim": int, "count": int, "files": dict}
    for key, kind in expected.items():
        value = manifest.get(key)
        if not isinstance(value, kind) or isinstance(value, bool):  # JSON true is no count
            raise FormatError(path, key, kind.__name__, _shown(value))
    for key, minimum in (("dim", 1), ("count", 0)):
        if manifest[key] < minimum:
            raise FormatError(path, key, f"an integer >= {minimum}", str(manifest[key]))
    if manifest["metric"] not in METRIC_NAMES:
        raise FormatError(path, "metric", f"one of {list(METRIC_NAMES)}", repr(manifest["metric"]))
    if not isinstance(manifest.get("search_parameters", ""), str):
        raise FormatError(
            path,
            "search_parameters",
            "a faiss parameter string such as 'nprobe=16'",
            _shown(manifest["search_parameters"]),
        )
    return manifest


def _shown(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else f"{text[:60]}… ({len(text)} characters)"


def read_checked(path: Path, entry: Any, manifest_path: Path) -> bytes:
    """The bytes of `path`, checked against the size and sha256 its manifest `entry` records.

    Checking the very bytes that are then parsed means a file swapped by a concurrent save can
    never be paired with another version's manifest.
    """
    if not isinstance(entry, dict) or not isinstance(entry.get("sha256"), str):
        raise FormatError(manifest_path, f"files.{path.name}", "an entry with its sha256")
    size = entry.get("bytes")
    if not isinstance(size, int) or isinstance(size, bool) or size < 0:
        raise FormatError(
            manifest_path, f"files.{path.name}.bytes", "a size in bytes", _shown(size)
        )
    what = f"listed in {manifest_path.name}"
    try:  # a regular file of the recorded size, checked before a byte is read (not /dev/zero)
        found = check_regular(path, what)
    except MissingInputError as exc:
        raise FormatError(path, "file", f"present ({what})", "missing") from exc
    data = read_regular_bytes(path, what, size) if found == size else b""
    if len(data) != size:
        raise FormatError(path, "size", f"{size} bytes", f"{found} bytes")
    if hashlib.sha256(data).hexdigest() != entry["sha256"]:
        raise FormatError(path, "sha256", entry["sha256"], "a different checksum (corrupt file)")
    return data


def parse_metadata(data: bytes, path: Path, count: int) -> list[dict]:
    """`count` metadata dicts from the bytes of a JSON-lines file (`path` names it in errors)."""
    try:
        lines = data.decode("utf-8").splitlines()
    except UnicodeDecodeError as exc:
        raise FormatError(path, "content", "UTF-8 JSON lines", str(exc)) from exc
    if len(lines) != count:
        raise FormatError(path, "lines", f"{count} metadata records", str(len(lines)))
    records = []
    for n, line in enumerate(lines, 1):
        try:
            record = json.loads(line)
        except json.JSONDecodeError as exc:
            raise FormatError(path, f"line {n}", "a JSON object", exc.msg) from exc
        except (ValueError, RecursionError) as exc:  # valid JSON past Python's limits
            raise FormatError(path, f"line {n}", JSON_LIMITS, str(exc)[:120]) from None
        if not isinstance(record, dict):
            raise FormatError(path, f"line {n}", "a JSON object", type(record).__name__)
        records.append(record)
    return records
