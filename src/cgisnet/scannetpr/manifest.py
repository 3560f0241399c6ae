"""Split-level steps and the manifest: tuples/<split>.json, eval/<split>.json, manifest.json.

They are cheap functions of the per-scan records, so they are recomputed in memory on every run
and written only when their bytes differ from what is on disk (a finished build writes nothing).
`manifest.json` is written last: its presence means the whole build is complete.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cgisnet.io.artifacts import MANIFEST_FORMAT, SEGMENTATION_FORMAT
from cgisnet.io.errors import InputError
from cgisnet.io.hashing import stable_hash
from cgisnet.io.jsonio import json_bytes, write_if_changed
from cgisnet.io.layout import BuildLayout, keyframe_id
from cgisnet.io.scan_record import read_scan_record
from cgisnet.scannetpr.clouds import damaged_clouds
from cgisnet.scannetpr.config import SEGMENTATION_SPLITS, BuildConfig
from cgisnet.scannetpr.ground_truth import ground_truth_document
from cgisnet.scannetpr.tuples import ScanKeyframes, tuples_document


def scan_keyframes(scan: str, record: dict) -> ScanKeyframes:
    """The keyframes of `scan` (its id comes from the split list: a record need not repeat it)."""
    kfs = record.get("keyframes", [])
    return ScanKeyframes(
        scan=scan,
        scene=record.get("scene", scan),
        frames=[int(k["frame"]) for k in kfs],
        centroids_world=np.array([k["centroid_world"] for k in kfs], np.float64).reshape(-1, 3),
    )


def summarise(splits: dict[str, list[str]], records: dict[str, dict], evals: dict[str, dict]):
    """Counts per split, frames skipped per reason, scans failed with their reasons, and what was
    read but not used: labels that map to nothing, scans left unlabelled, NaN vertices, keyframe
    colour images that could not be read, keyframes refused a 4,096-point cloud; and the
    keyframes whose 4,096-point cloud is padded with duplicates."""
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
    return {
        "splits": per_split,
        "frames_skipped": skipped,
        "scans_failed": failed,
        **_unused_input(records),
    }


def _unused_input(records: dict[str, dict]) -> dict:
    """Per scan: labelled points whose label maps to nothing, why a scan with annotation files is
    unlabelled, vertices dropped for NaN coordinates, keyframes kept without their unreadable
    colour image, keyframes without a 4,096-point cloud (no point in the depth box), keyframes
    whose 4,096-point cloud is padded (fewer than 4,096 points); only the scans that have any."""
    unmapped, unlabelled, nonfinite, images, refused, padded = {}, {}, {}, {}, {}, {}
    for s, rec in records.items():
        labels = rec.get("labels") or {}
        if labels.get("unmapped_points"):
            unmapped[s] = {k: labels[k] for k in ("unmapped_points", "labelled_points")}
        if labels.get("unlabelled"):
            unlabelled[s] = labels["unlabelled"]
        if rec.get("num_nonfinite_vertices"):
            nonfinite[s] = rec["num_nonfinite_vertices"]
        if rec.get("images_unreadable"):
            images[s] = rec["images_unreadable"]
        if rec.get("points4096_refused"):
            refused[s] = rec["points4096_refused"]
        if rec.get("points4096_padded"):
            padded[s] = rec["points4096_padded"]
    return {
        "unmapped_label_points": sum(v["unmapped_points"] for v in unmapped.values()),
        "labels_unmapped": unmapped,
        "scans_unlabelled": unlabelled,
        "nonfinite_vertices": nonfinite,
        "images_unreadable": images,
        "points4096_refused": refused,
        "points4096_padded": padded,
    }


def _segmentation_documents(splits: dict[str, list[str]], records: dict[str, dict]) -> dict:
    """`segmentation/<split>.json` of the train and val splits: every stored candidate cloud
    (keyframes and the other usable frames), scan by scan in frame order."""
    docs = {}
    for split in SEGMENTATION_SPLITS:
        clouds = []
        for s in splits.get(split, []):
            entries = [*records[s].get("keyframes", []), *records[s].get("frames", [])]
            for e in sorted(entries, key=lambda e: int(e["frame"])):
                clouds.append(
                    {
                        "id": keyframe_id(s, e["frame"]),
                        "scan": s,
                        "frame": e["frame"],
                        "cloud": e["cloud"],
                        "num_points": e["num_points"],
                    }
                )
        if clouds:
            docs[split] = {"format": SEGMENTATION_FORMAT, "split": split, "clouds": clouds}
    return docs


def _check_clouds(layout: BuildLayout, records: dict[str, dict]) -> None:
    """The manifest may list only files (clouds, images, baseline clouds) that are on disk as
    their records say."""
    for s, record in records.items():
        damaged = damaged_clouds(layout.root, record)
        if damaged:
            raise InputError(
                f"{layout.root}: scan {s} lists {len(damaged)} file(s) missing or "
                f"changed on disk (e.g. {damaged[0]}); something else wrote into the folder: "
                "re-run the build"
            )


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
    _check_clouds(layout, records)
    written: list[str] = []
    evals: dict[str, dict] = {}
    keyframes = []
    segmentation = _segmentation_documents(splits, records) if cfg.segmentation_frames else {}
    for split, doc in segmentation.items():
        if write_if_changed(layout.resolve(layout.segmentation_rel(split)), json_bytes(doc, True)):
            written.append(layout.segmentation_rel(split))
    for split, scans in splits.items():
        members = [scan_keyframes(s, records[s]) for s in scans]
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
                        "image": kf.get("image"),
                        "points4096": kf.get("points4096"),
                        "points8192": kf.get("points8192"),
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
                "unmapped_label_points": (records[s].get("labels") or {}).get("unmapped_points", 0),
                "num_keyframes": len(records[s].get("keyframes", [])),
                "num_candidates": len(records[s].get("candidates", [])),
                "skipped": records[s].get("skipped", {}),
                "images_unreadable": records[s].get("images_unreadable", 0),
                "points4096_refused": records[s].get("points4096_refused", 0),
                "points4096_padded": records[s].get("points4096_padded", 0),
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
