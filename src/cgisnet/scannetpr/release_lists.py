"""The authors' ScanNetPR lists and calibrations (docs/paper.md E.5), read and checked.

Beside `scans/`, the official release has `VLAD_triplets/vlad_pcd.pkl` (scan → keyframe file names
in frame order), `VLAD_triplets/vlad_pos_neg.pkl` (scan → one (positive indices, negative indices)
per keyframe), `VLAD_triplets/pcd_size.pkl` (scan → points per keyframe) and, at its root, the
calibrations `neighbors_limits.pkl`, `batch_limits.pkl`, `max_in_limits.pkl` (dicts of numbers).
Each is optional here; each present one is read by `io.safe_pickle` (containers, numbers,
strings, NumPy arrays only) and checked against the release's clouds:

- `vlad_pcd`: a scan's list must be its `input_pcd_0mean/` files in frame order (the official
  loader reads exactly that list);
- `pcd_size`: one count per keyframe, each the points of its cloud;
- `vlad_pos_neg`: one pair per keyframe, indices in range; the pairs are then recomputed from the
  world centroids (< positive_m, > negative_m) and the agreement counted.

A list that does not match the clouds is a `FormatError` naming the file, the scan and the first
difference; disagreeing pairs are counted in `release_check.json` (and logged), not refused.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from cgisnet.io.errors import FormatError
from cgisnet.io.jsonio import read_json_or_none, write_json
from cgisnet.io.layout import BuildLayout
from cgisnet.io.safe_pickle import load_pickle

log = logging.getLogger(__name__)

VLAD_DIR = "VLAD_triplets"
LISTS = ("vlad_pcd", "vlad_pos_neg", "pcd_size")
CALIBRATIONS = ("neighbors_limits", "batch_limits", "max_in_limits")
CHECK_FILE = "release_check.json"


def release_root(scans_root: Path) -> Path:
    """The release's root (the folder holding `scans/` and `VLAD_triplets/`) from `--scans`."""
    scans_root = Path(scans_root)
    if (scans_root / VLAD_DIR).is_dir() or (scans_root / "scans").is_dir():
        return scans_root
    return scans_root.parent if scans_root.name == "scans" else scans_root


def _indices(value: Any) -> list[int] | None:
    """A list / tuple / integer array of indices as ints, else None."""
    if isinstance(value, np.ndarray):
        value = value.reshape(-1).tolist() if value.dtype.kind in "iu" or value.size == 0 else None
    if not isinstance(value, list | tuple):
        return None
    if not all(isinstance(i, int | np.integer) and not isinstance(i, bool) for i in value):
        return None
    return [int(i) for i in value]


def _per_scan(path: Path, data: Any) -> dict[str, Any]:
    if not isinstance(data, dict) or not all(isinstance(k, str) for k in data):
        raise FormatError(path, "pickle", "a dict scan → list (as the official scripts write)")
    return data


def read_release_lists(root: Path) -> dict[str, Any]:
    """The lists and calibrations present under `root`, read and checked for their shape."""
    found: dict[str, Any] = {}
    for name in LISTS:
        path = root / VLAD_DIR / f"{name}.pkl"
        if not path.exists():
            continue
        data = _per_scan(path, load_pickle(path))
        for scan, entries in data.items():
            entries = list(entries) if isinstance(entries, list | tuple | np.ndarray) else None
            if entries is None:
                raise FormatError(path, scan, "a list per scan")
            if name == "vlad_pcd" and not all(isinstance(e, str) for e in entries):
                raise FormatError(path, scan, "keyframe file names (strings)")
            if name == "pcd_size" and _indices(entries) is None:
                raise FormatError(path, scan, "point counts (integers)")
            if name == "vlad_pos_neg":
                pairs = [e for e in entries if isinstance(e, list | tuple) and len(e) == 2]
                if len(pairs) != len(entries) or any(_indices(i) is None for p in pairs for i in p):
                    raise FormatError(path, scan, "(positive indices, negative indices) pairs")
        found[name] = (path, data)
    for name in CALIBRATIONS:
        path = root / f"{name}.pkl"
        if path.exists():
            data = _per_scan(path, load_pickle(path))
            if not all(_is_number(v) for v in data.values()):
                raise FormatError(path, "pickle", "numbers keyed by calibration (a dict)")
            found[name] = (path, data)
    return found


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float | np.integer | np.floating) and not isinstance(v, bool)


def _pairs(centroids: np.ndarray, positive_m: float, negative_m: float) -> list[tuple[set, set]]:
    d = np.linalg.norm(centroids[:, None] - centroids[None], axis=-1)
    eye = np.eye(len(d), dtype=bool)
    return [
        (set(np.flatnonzero((row < positive_m) & ~e)), set(np.flatnonzero(row > negative_m)))
        for row, e in zip(d, eye, strict=True)
    ]


def check_scan(scan: str, record: dict, lists: dict[str, Any], cfg) -> dict[str, int]:
    """One scan's record against the lists; returns its pair agreement counts."""
    keyframes = record.get("keyframes", [])
    names = [Path(k["cloud"]).name for k in keyframes]
    counts = {"pairs_same": 0, "pairs_differ": 0}
    if "vlad_pcd" in lists:
        path, data = lists["vlad_pcd"]
        listed = [str(n) for n in data.get(scan, [])]
        if listed != names:
            pairs = enumerate(zip(listed, names, strict=False))
            first = next((i for i, (a, b) in pairs if a != b), None)
            where = (
                f"at keyframe {first}: {listed[first]} listed, {names[first]} on disk"
                if first is not None
                else f"{len(listed)} listed, {len(names)} keyframe clouds with valid poses"
            )
            raise FormatError(path, scan, "its input_pcd_0mean/ files in frame order", where)
    if "pcd_size" in lists:
        path, data = lists["pcd_size"]
        sizes = _indices(list(data.get(scan, [])))
        got = [int(k["num_points"]) for k in keyframes]
        if sizes != got:
            raise FormatError(path, scan, f"the clouds' point counts {got[:5]}…", str(sizes)[:80])
    if "vlad_pos_neg" in lists and keyframes:
        path, data = lists["vlad_pos_neg"]
        entries = list(data.get(scan, []))
        if len(entries) != len(keyframes):
            raise FormatError(path, scan, f"{len(keyframes)} (pos, neg) pairs", str(len(entries)))
        centroids = np.array([k["centroid_world"] for k in keyframes], np.float64)
        mine = _pairs(centroids, cfg.positive_m, cfg.negative_m)
        for j, ((pos, neg), (my_pos, my_neg)) in enumerate(zip(entries, mine, strict=True)):
            theirs = (set(_indices(pos)), set(_indices(neg)))
            if any(i < 0 or i >= len(keyframes) for i in theirs[0] | theirs[1]):
                raise FormatError(path, f"{scan}[{j}]", f"indices in 0…{len(keyframes) - 1}")
            counts["pairs_same" if theirs == (my_pos, my_neg) else "pairs_differ"] += 1
    return counts


def check_release(scans_root: Path, out: Path, scans: list[str], cfg) -> dict[str, Any]:
    """Read and check the release's lists against the records of `scans` just written under
    `out`; writes `out/release_check.json` and returns it."""
    root = release_root(scans_root)
    lists = read_release_lists(root)
    report: dict[str, Any] = {
        "root": root.as_posix(),
        "read": {name: path.as_posix() for name, (path, _) in lists.items()},
        "absent": [n for n in LISTS + CALIBRATIONS if n not in lists],
        "scans_checked": 0,
        "pairs_same": 0,
        "pairs_differ": 0,
    }
    for scan in scans:
        record = read_json_or_none(BuildLayout(out).scan_record(scan))
        if not isinstance(record, dict) or record.get("status") != "ok":
            continue
        for key, n in check_scan(scan, record, lists, cfg).items():
            report[key] += n
        report["scans_checked"] += 1
    if report["pairs_differ"]:
        log.warning(
            "release: %d of %d keyframes' (positive, negative) lists in vlad_pos_neg.pkl differ "
            "from the %g m / %g m rule on the world centroids (%s)",
            report["pairs_differ"],
            report["pairs_differ"] + report["pairs_same"],
            cfg.positive_m,
            cfg.negative_m,
            out / CHECK_FILE,
        )
    write_json(out / CHECK_FILE, report)
    return report
