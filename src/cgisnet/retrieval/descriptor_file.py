"""The descriptors file of `cgisnet extract`: one `.npz` (`keys` unicode, `descriptors` float32,
the method, its config as JSON, the split and the time per cloud), no pickles.

`load_descriptors` reads a file a user hands `cgisnet evaluate --descriptors`, which may be
damaged or hostile: it is a regular file of a plausible size (`io.files`), a zip whose members
are stored or deflated, each member an `.npy` whose declared shape is checked against the bytes
it holds *before* the array is allocated, and the descriptors finite. Anything else is a
`FormatError` naming the file and the part.
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.lib import format as npy

from cgisnet.io.atomic import atomic_open
from cgisnet.io.errors import FormatError
from cgisnet.io.files import check_regular
from cgisnet.io.jsonio import JSON_LIMITS

DESCRIPTORS_FORMAT = "cgisnet.descriptors/1"
MAX_FILE_BYTES = 1 << 34
"""16 GiB: a million 4,096-d descriptors."""
MEMBERS = ("format", "keys", "descriptors", "method", "config", "split", "seconds_per_cloud")
"""The arrays `save_descriptors` writes; others in a file are not read."""
_METHODS = (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED)
_HEADERS = {(1, 0): npy.read_array_header_1_0, (2, 0): npy.read_array_header_2_0}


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


def _read_member(archive: zipfile.ZipFile, info: zipfile.ZipInfo, path: Path) -> np.ndarray:
    """One `.npy` member, its header checked against its size before the array is made."""
    name = info.filename.removesuffix(".npy")
    if info.compress_type not in _METHODS:
        raise FormatError(path, name, "a stored or deflated member", f"method {info.compress_type}")
    with archive.open(info) as f:
        try:
            version = npy.read_magic(f)
            if version not in _HEADERS:
                raise ValueError(f"npy version {version}")
            shape, fortran, dtype = _HEADERS[version](f)
        except (ValueError, TypeError, SyntaxError, OverflowError) as exc:
            raise FormatError(path, name, "an .npy array header", str(exc)[:120]) from None
        if dtype.hasobject or dtype.itemsize == 0:
            raise FormatError(path, name, "an array of numbers or text", f"dtype {dtype}")
        count = 1
        for n in shape:
            count *= n
        if count * dtype.itemsize != info.file_size - f.tell():
            raise FormatError(
                path,
                name,
                f"{info.file_size - f.tell()} bytes of data after its header",
                f"shape {shape} of {dtype} ({count * dtype.itemsize} bytes)",
            )
        data = f.read(count * dtype.itemsize)
    order = "F" if fortran else "C"
    return np.frombuffer(data, dtype, count).reshape(shape, order=order).copy(order="K")


def _read_arrays(path: Path) -> dict[str, np.ndarray]:
    size = check_regular(path, "a descriptors .npz", MAX_FILE_BYTES)
    try:
        with zipfile.ZipFile(path) as archive:
            infos = {i.filename.removesuffix(".npy"): i for i in archive.infolist()}
            for info in infos.values():  # stored members hold no more than the file
                if info.file_size > max(size, info.compress_size * 1100):
                    raise FormatError(
                        path,
                        info.filename,
                        "a member its file can hold",
                        f"{info.file_size} bytes declared",
                    )
            return {k: _read_member(archive, infos[k], path) for k in MEMBERS if k in infos}
    except FormatError:
        raise
    except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, EOFError, ValueError) as exc:
        raise FormatError(
            path, "file", "a descriptors .npz (a zip of .npy)", str(exc)[:120]
        ) from None
    except (NotImplementedError, RuntimeError) as exc:  # zipfile: an unknown method, encrypted
        raise FormatError(path, "file", "a plain .npz", str(exc)[:120]) from None


def _text(arrays: dict[str, np.ndarray], name: str, path: Path, default: str = "") -> str:
    value = arrays.get(name, np.array(default))
    if value.shape != () or value.dtype.kind != "U":
        raise FormatError(path, name, "one string", f"{value.dtype} {value.shape}")
    return str(value)


def load_descriptors(path: str | Path) -> DescriptorFile:
    """Read a `.npz` written by `save_descriptors` (FormatError naming what is wrong)."""
    path = Path(path)
    arrays = _read_arrays(path)
    for name in ("keys", "descriptors"):
        if name not in arrays:
            raise FormatError(path, name, "an array", "absent")
    keys, x = arrays["keys"], arrays["descriptors"]
    if keys.ndim != 1 or keys.dtype.kind != "U":
        raise FormatError(path, "keys", "a 1-d unicode array", f"{keys.dtype} {keys.shape}")
    if x.ndim != 2 or len(x) != len(keys) or x.dtype != np.float32 or x.shape[1] < 1:
        raise FormatError(
            path, "descriptors", f"({len(keys)}, dim) float32", f"{x.dtype} {x.shape}"
        )
    bad = ~np.isfinite(x).all(axis=1)
    if bad.any():
        row = int(np.argmax(bad))
        raise FormatError(
            path,
            f"descriptors row {row} ({keys[row]})",
            "finite values",
            f"NaN or infinity in {int(bad.sum())} of {len(x)} rows",
        )
    if len(set(keys.tolist())) != len(keys):
        raise FormatError(path, "keys", "each keyframe once", "a repeated key")
    text = _text(arrays, "config", path, "{}")
    try:
        config = json.loads(text)
    except json.JSONDecodeError as exc:
        raise FormatError(path, "config", "a JSON object", exc.msg) from exc
    except (ValueError, RecursionError) as exc:
        raise FormatError(path, "config", JSON_LIMITS, str(exc)[:120]) from None
    if not isinstance(config, dict):
        raise FormatError(path, "config", "a JSON object", type(config).__name__)
    seconds = arrays.get("seconds_per_cloud", np.array(0.0))
    if seconds.shape != () or seconds.dtype.kind not in "fiu" or not np.isfinite(seconds):
        raise FormatError(path, "seconds_per_cloud", "one finite number", repr(seconds)[:60])
    return DescriptorFile(
        keys=[str(k) for k in keys],
        descriptors=x,
        method=_text(arrays, "method", path),
        config=config,
        split=_text(arrays, "split", path),
        seconds_per_cloud=float(seconds),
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
