"""Split-level steps and the manifest: tuples/<split>.json, eval/<split>.json, manifest.json.

They are cheap functions of the per-scan records, so they are recomputed in memory on every run
and written only when their bytes differ from what is on disk (a finished build writes nothing).
`manifest.json` is written last: its presence means the whole build is complete.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cgisnet.atomic import atomic_write_bytes
from cgisnet.build.artifacts import json_bytes, read_json
from cgisnet.build.clouds import record_path
from cgisnet.build.config import BuildConfig, stable_hash
from cgisnet.build.ground_truth import ground_truth_document, keyframe_id
from cgisnet.build.tuples import ScanKeyframes, tuples_document

MANIFEST_FORMAT = "cgisnet.build.manifest/1"


def write_if_changed(path: Path, data: bytes) -> bool:
    """Write `data` atomically unless the file already holds exactly these bytes."""
    try:
        if path.read_bytes() == data:
            return False
    except OSError:
        pass
    atomic_write_bytes(path, data)
    return True


def scan_keyframes(record: dict) -> ScanKeyframes:
    kfs = record.get("keyframes", [])
    return ScanKeyframes(
        scan=record["scan"],
        scene=record.get("scene", record["scan"]),
        frames=[int(k["frame"]) for k in kfs],
        centroids_world=np.array([k["centroid_world"] for k in kfs], np.float64).reshape(-1, 3),
    )


def summarise(splits: dict[str, list[str]], records: dict[str, dict], evals: dict[str, dict]):
    """Counts per split, frames skipped per reason, scans failed with their reasons."""
    per_split = {}
    skipped: dict[str, int] = {}
    failed = {}
    for split, scans in splits.items():
        kf = sum(len(records[s].get("keyframes", [])) for s in scans)
        per_split[split] = {
            "scans": len(scans),
            "scans_ok": sum(records[s].get("status") == "ok" for s in scans),
            "keyframes": kf,
            "database": len(evals[split]["database"]),
            "queries": len(evals[split]["queries"]),
        }
        for s in scans:
            for reason, n in records[s].get("skipped", {}).items():
                skipped[reason] = skipped.get(reason, 0) + n
            if records[s].get("status") != "ok":
                failed[s] = records[s].get("error", "unknown error")
    return {"splits": per_split, "frames_skipped": skipped, "scans_failed": failed}


def finish_build(
    out: Path,
    cfg: BuildConfig,
    splits: dict[str, list[str]],
    sources: dict,
    missing: dict[str, list[str]] | None = None,
) -> tuple[dict, list[str]]:
    """Write the split-level artifacts and the manifest from the per-scan records.

    `splits` maps split → scan ids (in split-file order); every scan must have its record.
    `sources` is recorded as is (where the scans came from). Returns (manifest, files written).
    """
    out = Path(out)
    records = {s: read_json(record_path(out, s)) for scans in splits.values() for s in scans}
    written: list[str] = []
    evals: dict[str, dict] = {}
    keyframes = []
    for split, scans in splits.items():
        members = [scan_keyframes(records[s]) for s in scans]
        tup = tuples_document(split, members, cfg.positive_m, cfg.negative_m)
        evals[split] = ground_truth_document(split, members, cfg.database_m, cfg.success_m)
        for name, doc in ((f"tuples/{split}.json", tup), (f"eval/{split}.json", evals[split])):
            if write_if_changed(out / name, json_bytes(doc, compact=True)):
                written.append(name)
        in_db = set(evals[split]["database"])
        for s in scans:
            rec = records[s]
            for kf in rec.get("keyframes", []):
                kid = keyframe_id(s, kf["frame"])
                keyframes.append(
                    {
                        "id": kid,
                        "split": split,
                        "scene": rec.get("scene", s),
                        "scan": s,
                        "frame": kf["frame"],
                        "index": kf["index"],
                        "cloud": kf["cloud"],
                        "centroid_world": kf["centroid_world"],
                        "camera_centre": kf["camera_centre"],
                        "pose": kf["pose"],
                        "num_points": kf["num_points"],
                        "recipe": kf["recipe"],
                        "database": kid in in_db,
                    }
                )
    manifest = {
        "format": MANIFEST_FORMAT,
        "config": cfg.to_dict(),
        "config_hash": stable_hash(cfg.to_dict()),
        "sources": sources,
        "splits": splits,
        "split_order": list(splits),
        "missing_scans": missing or {},
        "scans": {
            s: {
                "split": split,
                "scene": records[s].get("scene", s),
                "status": records[s].get("status"),
                "error": records[s].get("error"),
                "has_labels": records[s].get("has_labels", False),
                "num_keyframes": len(records[s].get("keyframes", [])),
                "num_candidates": len(records[s].get("candidates", [])),
                "skipped": records[s].get("skipped", {}),
                "record": record_path(Path("."), s).as_posix(),
            }
            for split, scans in splits.items()
            for s in scans
        },
        "tuples": {split: f"tuples/{split}.json" for split in splits},
        "eval": {split: f"eval/{split}.json" for split in splits},
        "keyframes": keyframes,
        "summary": summarise(splits, records, evals),
    }
    if write_if_changed(out / "manifest.json", json_bytes(manifest, compact=True)):
        written.append("manifest.json")
    return manifest, written


def load_manifest(path: str | Path) -> dict:
    """Read `manifest.json` (a folder is taken to mean its manifest.json)."""
    path = Path(path)
    if path.is_dir():
        path = path / "manifest.json"
    manifest = read_json(path)
    if manifest.get("format") != MANIFEST_FORMAT:
        from cgisnet.errors import FormatError

        raise FormatError(path, "format", MANIFEST_FORMAT, str(manifest.get("format")))
    return manifest


def cloud_path(manifest_dir: str | Path, keyframe: dict) -> Path:
    """Where a keyframe's PLY is: relative paths are relative to the manifest's folder."""
    return Path(manifest_dir) / keyframe["cloud"]
