"""Prepared clouds in one `.npz` (what a place database keeps beside its index, so a query
registers against stored keypoints instead of re-reading and re-preparing clouds).

Members: `keys` (the entries' keys, unicode), `offsets` (M + 1 int64: entry i owns rows
offsets[i]:offsets[i+1]), `xyz`, `normals`, `rgb`, `fpfh`, and with network features
`net_offsets`, `net_xyz`, `net_features`; `info` a JSON string (what the keypoints were prepared
with: the registration settings and, for network features, the checkpoint's digest). Read with
`np.load(allow_pickle=False)`; every member's shape and finiteness is checked.
"""

from __future__ import annotations

import io
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from cgisnet.io.atomic import atomic_open
from cgisnet.io.errors import FormatError
from cgisnet.registration.cloud import RegCloud

STORE_FORMAT = "cgisnet.registration/1"


def _packed(parts: Sequence[np.ndarray], width: int, dtype) -> tuple[np.ndarray, np.ndarray]:
    offsets = np.zeros(len(parts) + 1, np.int64)
    offsets[1:] = np.cumsum([len(p) for p in parts])
    rows = [np.asarray(p, dtype).reshape(-1, width) for p in parts]
    return offsets, (np.concatenate(rows) if rows else np.zeros((0, width), dtype))


def save_clouds(
    path: str | Path, keys: Sequence[str], clouds: Sequence[RegCloud], info: dict
) -> None:
    """Write `clouds` (one per key) atomically to `path`."""
    if len(keys) != len(clouds):
        raise ValueError(f"{len(keys)} keys for {len(clouds)} clouds")
    arrays: dict[str, np.ndarray] = {"keys": np.array(list(keys), dtype=np.str_)}
    offsets, arrays["xyz"] = _packed([c.xyz for c in clouds], 3, np.float64)
    arrays["offsets"] = offsets
    arrays["normals"] = _packed([c.normals for c in clouds], 3, np.float64)[1]
    arrays["rgb"] = _packed([c.rgb for c in clouds], 3, np.float32)[1]
    arrays["fpfh"] = _packed([c.fpfh for c in clouds], 33, np.float32)[1]
    arrays["centroids"] = np.array(
        [np.full(3, np.nan) if c.centroid_camera is None else c.centroid_camera for c in clouds],
        np.float64,
    ).reshape(-1, 3)
    if clouds and all(c.net_features is not None for c in clouds):
        width = clouds[0].net_features.shape[1]
        arrays["net_offsets"], arrays["net_xyz"] = _packed(
            [c.net_xyz for c in clouds], 3, np.float64
        )
        arrays["net_features"] = _packed([c.net_features for c in clouds], width, np.float32)[1]
    arrays["info"] = np.array(json.dumps({"format": STORE_FORMAT, **info}, sort_keys=True))
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    with atomic_open(path, "wb", fsync=True) as f:
        f.write(buffer.getvalue())


def _member(data, name: str, path: Path, dtype, width: int | None, rows: int | None) -> np.ndarray:
    if name not in data.files:
        raise FormatError(path, name, "a member of a registration store")
    a = data[name]
    if a.dtype != dtype or (width is not None and (a.ndim != 2 or a.shape[1] != width)):
        raise FormatError(path, name, f"{dtype} of width {width}", f"{a.dtype} {a.shape}")
    if rows is not None and len(a) != rows:
        raise FormatError(path, name, f"{rows} rows", str(len(a)))
    if a.dtype.kind == "f" and not np.isfinite(a).all():
        raise FormatError(path, name, "finite numbers", "NaN or infinite values")
    return a


def _offsets(data, name: str, path: Path, count: int) -> np.ndarray:
    off = _member(data, name, path, np.dtype(np.int64), None, count + 1)
    if off.ndim != 1 or off[0] != 0 or (np.diff(off) < 0).any():
        raise FormatError(path, name, "increasing offsets from 0")
    return off


def load_clouds(path: str | Path) -> tuple[list[str], list[RegCloud], dict]:
    """(keys, clouds, info) of a store written by `save_clouds`; FormatError if it is not one."""
    path = Path(path)
    try:
        data = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise FormatError(path, "file", "a registration store (.npz)", str(exc)[:200]) from exc
    with data:
        try:
            info = json.loads(str(data["info"])) if "info" in data.files else None
        except ValueError:
            info = None
        if not isinstance(info, dict) or info.get("format") != STORE_FORMAT:
            raise FormatError(path, "info", f"a JSON object of format {STORE_FORMAT!r}")
        keys = [str(k) for k in data["keys"]] if "keys" in data.files else None
        if keys is None:
            raise FormatError(path, "keys", "the entries' keys")
        off = _offsets(data, "offsets", path, len(keys))
        n = int(off[-1])
        cols = {
            name: _member(data, name, path, np.dtype(dt), w, n)
            for name, dt, w in (
                ("xyz", np.float64, 3),
                ("normals", np.float64, 3),
                ("rgb", np.float32, 3),
                ("fpfh", np.float32, 33),
            )
        }
        centroids = data["centroids"] if "centroids" in data.files else None
        if centroids is None or centroids.shape != (len(keys), 3) or centroids.dtype != np.float64:
            raise FormatError(path, "centroids", f"({len(keys)}, 3) float64")
        net = None
        if "net_features" in data.files:
            noff = _offsets(data, "net_offsets", path, len(keys))
            nn = int(noff[-1])
            nxyz = _member(data, "net_xyz", path, np.dtype(np.float64), 3, nn)
            feats = data["net_features"]
            nfeat = _member(data, "net_features", path, np.dtype(np.float32), feats.shape[-1], nn)
            net = (noff, nxyz, nfeat)
    clouds = []
    for i in range(len(keys)):
        s = slice(int(off[i]), int(off[i + 1]))
        c = centroids[i]
        extra = {"centroid_camera": c.copy() if np.isfinite(c).all() else None}
        if net is not None:
            t = slice(int(net[0][i]), int(net[0][i + 1]))
            extra.update(net_xyz=net[1][t], net_features=net[2][t])
        clouds.append(
            RegCloud(cols["xyz"][s], cols["normals"][s], cols["rgb"][s], cols["fpfh"][s], **extra)
        )
    return keys, clouds, info
