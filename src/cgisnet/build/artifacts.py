"""Writing and checking the builder's artifacts: atomic deterministic JSON, input fingerprints."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from cgisnet.atomic import atomic_write_bytes
from cgisnet.build.config import stable_hash
from cgisnet.errors import FormatError


def to_jsonable(obj: Any) -> Any:
    """Numpy scalars/arrays and paths to plain JSON types; non-finite floats refused."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        value = float(obj)
        if not math.isfinite(value):
            raise ValueError(f"non-finite float {value} in an artifact")
        return value
    if isinstance(obj, Path):
        return obj.as_posix()
    return obj


def json_bytes(obj: Any, compact: bool = False) -> bytes:
    """Deterministic JSON: sorted keys, floats as Python's shortest round-trip repr."""
    if compact:
        text = json.dumps(to_jsonable(obj), sort_keys=True, separators=(",", ":"))
    else:
        text = json.dumps(to_jsonable(obj), sort_keys=True, indent=1)
    return (text + "\n").encode()


def write_json(path: Path, obj: Any, compact: bool = False) -> None:
    """Atomic deterministic JSON write."""
    atomic_write_bytes(Path(path), json_bytes(obj, compact))


def read_json(path: Path) -> Any:
    """Read a JSON artifact; a truncated or malformed file is a FormatError."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise FormatError(path, f"line {exc.lineno}", "valid JSON", exc.msg) from exc


def read_json_or_none(path: Path) -> Any:
    """The JSON at `path`, or None if it is absent or unreadable (a step then redoes it)."""
    try:
        return read_json(path)
    except (OSError, FormatError):
        return None


def tree_fingerprint(paths: list[Path]) -> str:
    """Hash of (relative path, size, mtime) of every file under the given files/folders.

    Cheap (stat only) and changes when any input is replaced or edited; used to decide whether a
    per-scan step must be redone.
    """
    entries = []
    for root in paths:
        root = Path(root)
        if root.is_file():
            st = root.stat()
            entries.append([root.name, st.st_size, st.st_mtime_ns])
            continue
        for dirpath, dirnames, filenames in os.walk(root):
            dirnames.sort()
            for name in sorted(filenames):
                full = Path(dirpath) / name
                try:
                    st = full.stat()
                except OSError:
                    continue
                entries.append([full.relative_to(root).as_posix(), st.st_size, st.st_mtime_ns])
    return stable_hash(entries)
