"""JSON artifacts: one conversion to plain JSON types, deterministic bytes, atomic writes, reads
that name the file when it is malformed."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

import numpy as np

from cgisnet.io.atomic import atomic_write_bytes
from cgisnet.io.errors import FormatError
from cgisnet.io.files import read_regular_bytes


def to_jsonable(
    obj: Any, decimals: int | None = None, nonfinite: Literal["error", "null"] = "error"
) -> Any:
    """Numpy scalars / arrays, tuples and paths as plain JSON types.

    `decimals` rounds every float; a non-finite float raises (`nonfinite="error"`, for artifacts
    that must not hold one) or becomes null (`"null"`, for results where NaN means "no value").
    """
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v, decimals, nonfinite) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(v, decimals, nonfinite) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist(), decimals, nonfinite)
    if isinstance(obj, bool | np.bool_):
        return bool(obj)
    if isinstance(obj, int | np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        value = float(obj)
        if not math.isfinite(value):
            if nonfinite == "null":
                return None
            raise ValueError(f"non-finite float {value} in an artifact")
        return value if decimals is None else round(value, decimals)
    if isinstance(obj, Path):
        return obj.as_posix()
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def json_bytes(obj: Any, compact: bool = False) -> bytes:
    """Deterministic JSON: sorted keys, floats as Python's shortest round-trip repr."""
    if compact:
        text = json.dumps(to_jsonable(obj), sort_keys=True, separators=(",", ":"))
    else:
        text = json.dumps(to_jsonable(obj), sort_keys=True, indent=1)
    return (text + "\n").encode()


def write_json(path: str | Path, obj: Any, compact: bool = False) -> None:
    """Atomic deterministic JSON write."""
    atomic_write_bytes(Path(path), json_bytes(obj, compact))


def write_if_changed(path: str | Path, data: bytes) -> bool:
    """Write `data` atomically unless the file already holds exactly these bytes."""
    path = Path(path)
    try:
        if path.read_bytes() == data:
            return False
    except OSError:
        pass
    atomic_write_bytes(path, data)
    return True


JSON_LIMITS = "JSON within Python's limits (integers under 4300 digits, nesting under ~1000 deep)"
"""What `json.loads` refuses in valid JSON (a ValueError, a RecursionError), as errors say it."""


JSON_MAX_BYTES = 1 << 30
"""The largest JSON artifact read (a ScanNetPR manifest is ~20 MB): a larger file, or one that
is not a regular file (`/dev/zero`, a FIFO), is refused before it is read (`io.files`)."""


def read_json(path: str | Path, what: str = "a JSON file") -> Any:
    """Read a JSON artifact; a missing file is a MissingInputError, a malformed one (or one that
    is not a regular file of a plausible size) a FormatError (both name the file)."""
    path = Path(path)
    data = read_regular_bytes(path, what, JSON_MAX_BYTES)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise FormatError(path, "content", "UTF-8 JSON", str(exc)) from exc
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise FormatError(path, f"line {exc.lineno}", "valid JSON", exc.msg) from exc
    except (ValueError, RecursionError) as exc:  # valid JSON past Python's limits
        raise FormatError(path, "content", JSON_LIMITS, str(exc)[:120]) from None


def read_json_or_none(path: str | Path) -> Any:
    """The JSON at `path`, or None if it is absent or unreadable (a step then redoes it)."""
    try:
        return read_json(path)
    except (OSError, FormatError):
        return None
