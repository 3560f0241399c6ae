"""The calibration table of a built dataset: how it compares with ScanNetPR's published figures.

`dataset_stats(build_dir)` computes, per split, from the build's own artifacts (read through the
typed readers: `manifest.json`, `eval/<split>.json`, the keyframe clouds):
- rooms (scenes) and scans, scans per room;
- keyframes per scan (min / mean / max) and database entries per scan (mean);
- queries per database entry;
- the histogram of the keyframe clouds' point counts (as the manifest records them: after the
  4 cm grid), in ScanNetPR's bins (< 5,000, then per 1,000, ≥ 9,000);
- class frequencies: the share of the keyframe clouds' points per ScanNet-20 class (read from the
  clouds' labels; 0 = ignored / unlabelled, e.g. every point of an unannotated test split);
- when the scans come from a synthetic world (its `world.json` at the build's scans folder or one
  or two folders above it), how many test rooms share their colour scheme (room type and scheme
  number) with another room of the world, and with another test room.

`write_stats(build_dir)` writes `stats.json` (deterministic JSON) and `stats.md` (the table, our
figures beside ScanNetPR's) into the build folder, each only when its bytes change;
`cgisnet build` calls it as its last step. `SCANNETPR` holds the published figures.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from cgisnet.io.cloud import read_cloud_ply
from cgisnet.io.jsonio import json_bytes, read_json_or_none, write_if_changed
from cgisnet.io.labels import BENCHMARK_CLASS_NAMES, BENCHMARK_NYU40_IDS
from cgisnet.io.layout import BuildLayout
from cgisnet.io.manifest import Manifest

STATS_JSON = "stats.json"
STATS_MD = "stats.md"
FORMAT = "cgisnet.build.stats/1"

POINT_BINS = (5000, 6000, 7000, 8000, 9000)
"""Edges of the point-count histogram: < 5,000, 5,000–5,999, …, 8,000–8,999, ≥ 9,000."""
BIN_NAMES = ("<5000", "5000-5999", "6000-6999", "7000-7999", "8000-8999", ">=9000")

SCANNETPR: dict[str, dict[str, Any]] = {
    "train": {"rooms": 565, "scans": 1201, "keyframes": 35102,
              "points": {"<5000": 0.173, ">=9000": 0.550}},
    "val": {"rooms": 142, "scans": 312, "keyframes": 9693,
            "points": {"<5000": 0.176, ">=9000": 0.569}},
    "test": {"rooms": 100, "scans": 100, "keyframes": 3608, "database": 236, "queries": 3372,
             "keyframes_per_scan": {"min": 6, "mean": 36.08, "max": 136},
             "points": {"<5000": 0.174, ">=9000": 0.589}},
}  # fmt: skip
"""ScanNetPR's published figures (the authors' dataset summary and their test log): ScanNet's
train / val / test splits (565 / 142 / 100 rooms, 1,201 / 312 / 100 scans, 35,102 / 9,693 / 3,608
keyframe clouds); the test split's 236 database clouds and 3,372 queries, 6 to 136 keyframes per
scan; the share of keyframe clouds under 5,000 and from 9,000 points."""


def _mean(values: list[float]) -> float | None:
    return float(np.mean(values)) if values else None


def _scan_of(keyframe_id: str) -> str:
    return keyframe_id.rsplit("/", 1)[0]


def point_histogram(num_points: list[int]) -> dict[str, Any]:
    """Clouds per bin of `POINT_BINS` (`counts`) and their shares of all clouds (`shares`)."""
    idx = np.searchsorted(np.array(POINT_BINS), np.asarray(num_points, np.int64), side="right")
    counts = np.bincount(idx, minlength=len(BIN_NAMES))
    total = int(counts.sum())
    return {
        "clouds": total,
        "counts": {name: int(c) for name, c in zip(BIN_NAMES, counts, strict=True)},
        "shares": {
            name: (float(c) / total if total else 0.0)
            for name, c in zip(BIN_NAMES, counts, strict=True)
        },
    }


def class_shares(manifest: Manifest, keyframes: list) -> dict[str, Any]:
    """Points per ScanNet-20 class over the clouds of `keyframes` (their labels), and shares."""
    counts = np.zeros(41, np.int64)
    for kf in keyframes:
        label = read_cloud_ply(manifest.cloud_path(kf)).label
        counts += np.bincount(np.clip(label, 0, 40), minlength=41)
    total = int(counts.sum())
    names = dict(zip(BENCHMARK_NYU40_IDS, BENCHMARK_CLASS_NAMES, strict=True))
    points = {names[i]: int(counts[i]) for i in BENCHMARK_NYU40_IDS}
    points["ignored"] = total - sum(points.values())
    return {
        "points": total,
        "count": points,
        "share": {k: (v / total if total else 0.0) for k, v in points.items()},
    }


def find_world(scans_root: Path | None) -> tuple[Path, dict] | None:
    """The synthetic world's `world.json` at `scans_root` or one or two folders above it (the
    build may have been given the world's root, its `scans/` or one scan folder), or None."""
    if scans_root is None:
        return None
    for folder in (scans_root, *list(scans_root.parents)[:2]):
        doc = read_json_or_none(folder / "world.json")
        if isinstance(doc, dict) and isinstance(doc.get("scenes"), list) and "config" in doc:
            return folder / "world.json", doc
    return None


def scheme_sharing(world: dict, test_scenes: set[str]) -> dict[str, Any]:
    """How many of the build's test rooms share their colour scheme (room type, scheme number)
    with another room of the world, and with another of the build's test rooms."""
    scheme = {
        s["scene_id"]: (s.get("room_type"), s.get("style"))
        for s in world["scenes"]
        if isinstance(s, dict) and "scene_id" in s
    }
    rooms = sorted(s for s in test_scenes if s in scheme)
    everywhere = Counter(scheme.values())
    among_test = Counter(scheme[s] for s in rooms)
    return {
        "test_rooms": len(rooms),
        "schemes": len(everywhere),
        "test_rooms_sharing_with_any_room": sum(everywhere[scheme[s]] > 1 for s in rooms),
        "test_rooms_sharing_with_a_test_room": sum(among_test[scheme[s]] > 1 for s in rooms),
    }


def split_stats(manifest: Manifest, split: str) -> dict[str, Any]:
    """The calibration figures of one split (see the module docstring)."""
    scans = manifest.splits.get(split, [])
    info = manifest.doc.get("scans") or {}
    ok = [s for s in scans if (info.get(s) or {}).get("status") == "ok"]
    per_room = Counter((info.get(s) or {}).get("scene") or s.split("_")[0] for s in scans)
    rooms = sorted(per_room)
    keyframes = manifest.split_keyframes(split)
    per_scan = Counter(kf.scan for kf in keyframes)
    kf_counts = [per_scan[s] for s in ok]
    out: dict[str, Any] = {
        "rooms": len(rooms),
        "scans": len(scans),
        "scans_ok": len(ok),
        "scans_per_room": len(scans) / len(rooms) if rooms else None,
        "rooms_with_scans": {str(n): c for n, c in sorted(Counter(per_room.values()).items())},
        "keyframes": len(keyframes),
        "keyframes_per_scan": {
            "min": min(kf_counts) if kf_counts else None,
            "mean": _mean(kf_counts),
            "max": max(kf_counts) if kf_counts else None,
        },
        "points": point_histogram([kf.num_points for kf in keyframes]),
        "classes": class_shares(manifest, keyframes),
    }
    if split in (manifest.doc.get("eval") or {}):
        truth = manifest.ground_truth(split)
        db_per_scan = Counter(_scan_of(k) for k in truth.database)
        out["database"] = len(truth.database)
        out["queries"] = len(truth.queries)
        out["database_per_scan"] = _mean([db_per_scan[s] for s in ok])
        out["queries_per_database_entry"] = (
            len(truth.queries) / len(truth.database) if truth.database else None
        )
    return out


def dataset_stats(build_dir: str | Path) -> dict[str, Any]:
    """The calibration figures of a finished build (plain dicts; reads, writes nothing)."""
    manifest = Manifest.read(build_dir)
    order = manifest.doc.get("split_order") or sorted(manifest.splits)
    splits = {sp: split_stats(manifest, sp) for sp in order if manifest.splits.get(sp)}
    scans = (manifest.doc.get("sources") or {}).get("scans")
    found = find_world(Path(scans)) if scans else None
    world = None
    if found is not None:
        path, doc = found
        info = manifest.doc.get("scans") or {}
        test = {(info.get(s) or {}).get("scene") for s in manifest.splits.get("test", [])}
        world = {
            "path": path.as_posix(),
            "eval_rescans": doc.get("eval_rescans"),
            **scheme_sharing(doc, {s for s in test if s}),
        }
    return {"format": FORMAT, "dataset_id": manifest.dataset_id, "splits": splits, "world": world}


def _num(value: Any, digits: int = 1) -> str:
    if value is None:
        return "—"
    if isinstance(value, int):
        return f"{value:,}"
    return f"{value:,.{digits}f}"


def _pct(value: float | None) -> str:
    return "—" if value is None else f"{100 * value:.1f} %"


def _rows(stats: dict[str, Any]) -> list[tuple[str, dict[str, str], dict[str, str]]]:
    """(figure, ours per split, ScanNetPR per split) rows of the table."""
    splits = stats["splits"]

    def ours(fn) -> dict[str, str]:
        return {sp: fn(s) for sp, s in splits.items()}

    def theirs(fn) -> dict[str, str]:
        return {sp: fn(s) for sp, s in SCANNETPR.items()}

    def kf_mean(s: dict) -> str:
        if "keyframes_per_scan" in s:
            return _num(s["keyframes_per_scan"]["mean"])
        return _num(s["keyframes"] / s["scans"]) + " (derived)"

    def pr_db(s: dict) -> str:
        return _num(s["database"] / s["scans"], 2) if "database" in s else "—"

    def pr_q(s: dict) -> str:
        return _num(s["queries"] / s["database"]) if "database" in s else "—"

    kps = "keyframes_per_scan"
    return [
        ("rooms (scenes)", ours(lambda s: _num(s["rooms"])), theirs(lambda s: _num(s["rooms"]))),
        ("scans", ours(lambda s: _num(s["scans"])), theirs(lambda s: _num(s["scans"]))),
        ("scans per room", ours(lambda s: _num(s["scans_per_room"], 2)),
         theirs(lambda s: _num(s["scans"] / s["rooms"], 2))),
        ("keyframes", ours(lambda s: _num(s["keyframes"])), theirs(lambda s: _num(s["keyframes"]))),
        ("keyframes per scan, min", ours(lambda s: _num(s[kps]["min"])),
         theirs(lambda s: _num(s[kps]["min"]) if kps in s else "—")),
        ("keyframes per scan, mean", ours(lambda s: _num(s[kps]["mean"])), theirs(kf_mean)),
        ("keyframes per scan, max", ours(lambda s: _num(s[kps]["max"])),
         theirs(lambda s: _num(s[kps]["max"]) if kps in s else "—")),
        ("database entries per scan, mean", ours(lambda s: _num(s.get("database_per_scan"), 2)),
         theirs(pr_db)),
        ("queries per database entry", ours(lambda s: _num(s.get("queries_per_database_entry"))),
         theirs(pr_q)),
        ("clouds < 5,000 points", ours(lambda s: _pct(s["points"]["shares"]["<5000"])),
         theirs(lambda s: _pct(s["points"]["<5000"]))),
        ("clouds 5,000–8,999 points",
         ours(lambda s: _pct(sum(s["points"]["shares"][b] for b in BIN_NAMES[1:5]))),
         theirs(lambda s: _pct(1 - s["points"]["<5000"] - s["points"][">=9000"]))),
        ("clouds ≥ 9,000 points", ours(lambda s: _pct(s["points"]["shares"][">=9000"])),
         theirs(lambda s: _pct(s["points"][">=9000"]))),
    ]  # fmt: skip


def stats_markdown(stats: dict[str, Any]) -> str:
    """`stats.md`: our figures beside ScanNetPR's, per split; class shares; the world's schemes."""
    splits = [sp for sp in ("train", "val", "test") if sp in stats["splits"] or sp in SCANNETPR]
    head = " | ".join(f"ours {sp}" for sp in splits) + " | "
    head += " | ".join(f"ScanNetPR {sp}" for sp in splits)
    lines = [
        "# Calibration: this build beside ScanNetPR",
        "",
        "Written by `cgisnet build` (`cgisnet.scannetpr.stats`); the figures are in `stats.json`.",
        "ScanNetPR's are the published ones: ScanNet's splits (565 / 142 / 100 rooms), its test",
        "split's 236 database clouds and 3,372 queries, its point-count histogram per split.",
        "",
        f"| figure | {head} |",
        "|---|" + "---:|" * (2 * len(splits)),
    ]
    for name, ours, theirs in _rows(stats):
        cells = [ours.get(sp, "—") for sp in splits] + [theirs.get(sp, "—") for sp in splits]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += ["", "Share of the keyframe clouds' points per ScanNet-20 class:", ""]
    present = [sp for sp in splits if sp in stats["splits"]]
    lines.append("| class | " + " | ".join(present) + " |")
    lines.append("|---|" + "---:|" * len(present))
    for name in (*BENCHMARK_CLASS_NAMES, "ignored"):
        cells = [_pct(stats["splits"][sp]["classes"]["share"][name]) for sp in present]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    world = stats.get("world")
    if world:
        lines += [
            "",
            f"Synthetic world (`{Path(world['path']).name}`, eval rescans: "
            f"{world['eval_rescans']}): {world['schemes']} colour schemes; of its "
            f"{world['test_rooms']} test rooms, {world['test_rooms_sharing_with_any_room']} share "
            f"their scheme with another room and {world['test_rooms_sharing_with_a_test_room']} "
            "with another test room.",
        ]
    return "\n".join(lines) + "\n"


def write_stats(build_dir: str | Path) -> dict[str, Any]:
    """Compute the calibration figures of a finished build and write `stats.json` and
    `stats.md` into it (atomically, only when their bytes change); returns the figures. A
    `stats.json` of this very manifest (same `dataset_id`) is reused, not recomputed."""
    root = BuildLayout.of(build_dir).root
    stats = read_json_or_none(root / STATS_JSON)
    dataset_id = Manifest.read(root).dataset_id
    if not (
        isinstance(stats, dict)
        and stats.get("format") == FORMAT
        and stats.get("dataset_id") == dataset_id
    ):
        stats = dataset_stats(root)  # (reads every keyframe cloud: only when the build changed)
    write_if_changed(root / STATS_JSON, json_bytes(stats))
    write_if_changed(root / STATS_MD, stats_markdown(stats).encode())
    return stats
