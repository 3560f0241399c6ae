"""Split-level steps and the manifest: tuples/<split>.json, eval/<split>.json, manifest.json.

They are cheap functions of the per-scan records, so they are recomputed in memory on every run
and written only when their bytes differ from what is on disk (a finished build writes nothing).
`manifest.json` is written last: its presence means the whole build is complete.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cgisnet.io.artifacts import MANIFEST_FORMAT, SEGMENTATION_FORMAT, read_scan_record
from cgisnet.io.hashing import stable_hash
from cgisnet.io.jsonio import json_bytes, write_if_changed
from cgisnet.io.layout import BuildLayout, keyframe_id
from cgisnet.scannetpr.config import SEGMENTATION_SPLITS, BuildConfig
from cgisnet.scannetpr.ground_truth import ground_truth_document
from cgisnet.scannetpr.tuples import ScanKeyframes, tuples_document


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


def _segmentation_documents(splits: dict[str, list[str]], records: dict[str, dict]) -> dict:
    """`segmentation/<split>.json` of the train and val splits: every stored candidate cloud
    (keyframes and the other usable frames), scan by scan in frame order."""
    docs = {}
    for split in SEGMENTATION_SPLITS:
        clouds = []
        for s in splits.get(split, []):
            entries = [*records[s].get("keyframes", []), *records[s].get("frames", [])]
            for e in sorted(entries, key=lambda e: int(e["frame"])):
                clouds.append({"id": keyframe_id(s, e["frame"]), "scan": s, "frame": e["frame"],
                               "cloud": e["cloud"], "num_points": e["num_points"]})  # fmt: skip
        if clouds:
            docs[split] = {"format": SEGMENTATION_FORMAT, "split": split, "clouds": clouds}
    return docs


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
    layout = BuildLayout(Path(out))
    records = {
        s: read_scan_record(layout.scan_record(s)) for scans in splits.values() for s in scans
    }
    written: list[str] = []
    evals: dict[str, dict] = {}
    keyframes = []
    segmentation = _segmentation_documents(splits, records) if cfg.segmentation_frames else {}
    for split, doc in segmentation.items():
        if write_if_changed(layout.resolve(layout.segmentation_rel(split)), json_bytes(doc, True)):
            written.append(layout.segmentation_rel(split))
    for split, scans in splits.items():
        members = [scan_keyframes(records[s]) for s in scans]
        tup = tuples_document(split, members, cfg.positive_m, cfg.negative_m)
        evals[split] = ground_truth_document(split, members, cfg.database_m, cfg.success_m)
        for name, doc in ((layout.tuples_rel(split), tup), (layout.eval_rel(split), evals[split])):
            if write_if_changed(layout.resolve(name), json_bytes(doc, compact=True)):
                written.append(name)
        for s in scans:
            rec = records[s]
            for kf in rec.get("keyframes", []):
                keyframes.append(
                    {
                        "id": keyframe_id(s, kf["frame"]),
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
                "record": layout.scan_record_rel(s),
            }
            for split, scans in splits.items()
            for s in scans
        },
        "tuples": {split: layout.tuples_rel(split) for split in splits},
        "eval": {split: layout.eval_rel(split) for split in splits},
        "segmentation": {split: layout.segmentation_rel(split) for split in segmentation},
        "keyframes": keyframes,
        "summary": summarise(splits, records, evals),
    }
    if write_if_changed(layout.manifest, json_bytes(manifest, compact=True)):
        written.append(layout.manifest.name)
    return manifest, written
