"""The closing lines of a build: what was built, per split, and everything read but not used."""

from __future__ import annotations

from pathlib import Path

from cgisnet.scannet.label_audit import UNMAPPED_WARN_FRACTION
from cgisnet.scannetpr.scan_runs import BuildReport


def format_summary(report: BuildReport, out: Path) -> str:
    if not report.complete:
        return (
            f"shard done: {len(report.built)} scan(s) built, {len(report.up_to_date)} up to date; "
            f"{len(report.pending)} scan(s) of other shards pending (the manifest is written by the "
            "run that finds every scan done)"
        )
    summary = report.manifest["summary"]
    lines = []
    if report.nothing_to_do:
        lines.append(f"build is up to date, nothing to do: {out / 'manifest.json'}")
    else:
        lines.append(
            f"built {len(report.built)} scan(s) ({len(report.up_to_date)} already up to date), "
            f"wrote {len(report.written)} split-level file(s): {out / 'manifest.json'}"
        )
    lines.append(
        f"{'split':<10}{'scans':>7}{'ok':>6}{'keyframes':>11}{'database':>10}{'queries':>9}"
    )
    for split, c in summary["splits"].items():
        lines.append(
            f"{split:<10}{c['scans']:>7}{c['scans_ok']:>6}{c['keyframes']:>11}"
            f"{c['database']:>10}{c['queries']:>9}"
        )
    skipped = summary["frames_skipped"]
    if skipped:
        lines.append(
            "candidate frames not kept: "
            + ", ".join(f"{k} {v}" for k, v in sorted(skipped.items()))
        )
    for scan, why in sorted(summary["scans_failed"].items()):
        lines.append(f"scan failed: {scan}: {why}")
    lines.extend(_unused_input_lines(summary))
    for split, ids in report.manifest["missing_scans"].items():
        lines.append(
            f"split {split}: {len(ids)} listed scan(s) not found, e.g. {', '.join(ids[:3])}"
        )
    return "\n".join(lines)


def _unused_input_lines(summary: dict) -> list[str]:
    """What was read but not used: unmapped labels, unlabelled scans, NaN vertices, keyframe
    colour images that do not read, keyframes refused a 4,096-point cloud; and the keyframes whose
    4,096-point cloud is padded with duplicates."""
    lines = []
    unmapped = summary.get("labels_unmapped", {})
    if unmapped:
        lines.append(
            f"labelled points whose label maps to nothing (ignored): "
            f"{summary['unmapped_label_points']} in {len(unmapped)} scan(s)"
        )
    for scan, n in sorted(unmapped.items()):
        if n["unmapped_points"] > UNMAPPED_WARN_FRACTION * n["labelled_points"]:
            lines.append(
                f"warning: {scan}: {n['unmapped_points']} of {n['labelled_points']} labelled "
                "points map to nothing (see its record's 'labels')"
            )
    for scan, why in sorted(summary.get("scans_unlabelled", {}).items()):
        lines.append(f"scan unlabelled: {scan}: {why}")
    nonfinite = summary.get("nonfinite_vertices", {})
    if nonfinite:
        lines.append(
            f"mesh vertices with NaN/inf coordinates dropped: {sum(nonfinite.values())} in "
            f"{len(nonfinite)} scan(s): "
            + ", ".join(f"{s} {n}" for s, n in sorted(nonfinite.items()))
        )
    unreadable = summary.get("images_unreadable", {})
    if unreadable:
        lines.append(
            f"keyframes kept without a colour image (unreadable; see 'image_detail' in the "
            f"scan's record): {sum(unreadable.values())} in {len(unreadable)} scan(s): "
            + ", ".join(f"{s} {n}" for s, n in sorted(unreadable.items()))
        )
    refused = summary.get("points4096_refused", {})
    if refused:
        lines.append(
            f"keyframes without a 4,096-point cloud (no point in the depth box; see "
            f"'points4096_detail' in the scan's record): {sum(refused.values())} in "
            f"{len(refused)} scan(s): " + ", ".join(f"{s} {n}" for s, n in sorted(refused.items()))
        )
    padded = summary.get("points4096_padded", {})
    if padded:
        lines.append(
            f"keyframes whose 4,096-point cloud is padded with duplicates (fewer than 4,096 points "
            f"in the depth box or after the finest grid; see 'points4096_padded' in the scan's "
            f"record): {sum(padded.values())} in {len(padded)} scan(s): "
            + ", ".join(f"{s} {n}" for s, n in sorted(padded.items()))
        )
    return lines
