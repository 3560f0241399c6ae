"""The output scan folder: what belongs there, the finished marker (`import.json`), the summary."""

from __future__ import annotations

import json
import logging
import shutil
from dataclasses import dataclass, field
from pathlib import Path

from cgisnet.io.atomic import atomic_write_bytes
from cgisnet.io.errors import InputError, OutputExistsError
from cgisnet.io.jsonio import read_json_or_none

log = logging.getLogger(__name__)

MARKER = "import.json"
FRAME_DIRS = ("color", "depth", "pose", "intrinsic")


@dataclass
class ImportSummary:
    """What an import did (also stored under `summary` in `import.json`)."""

    scan_dir: Path
    """The scan folder written."""
    layout: str
    """The source layout."""
    frames_imported: int
    """Frames written, numbered 0..n-1."""
    frames_skipped: int
    """Frames of the (stepped) source sequence that were not written."""
    skipped_by_reason: dict[str, int] = field(default_factory=dict)
    """Skipped frames per reason kind."""
    fused_points: int = 0
    """Points of the fused reconstruction (`_vh_clean.ply`)."""
    coarse_points: int = 0
    """Points of the low-resolution reconstruction (`_vh_clean_2.ply`)."""
    bounds_min_m: list[float] = field(default_factory=list)
    """World-frame minimum corner of the fused cloud, metres."""
    bounds_max_m: list[float] = field(default_factory=list)
    """World-frame maximum corner of the fused cloud, metres."""
    seconds: float = 0.0
    """Wall time of the import."""
    already_done: bool = False
    """True when the scan was complete already and nothing was done."""

    @property
    def extent_m(self) -> list[float]:
        """Size of the fused cloud's bounding box along x, y, z, metres."""
        return [hi - lo for lo, hi in zip(self.bounds_min_m, self.bounds_max_m, strict=True)]

    def to_json(self) -> dict:
        d = {k: v for k, v in self.__dict__.items() if k not in ("scan_dir", "already_done")}
        d["extent_m"] = self.extent_m
        return d

    @classmethod
    def from_json(cls, scan_dir: Path, d: dict, already_done: bool) -> ImportSummary:
        keys = set(cls.__dataclass_fields__) - {"scan_dir", "already_done"}
        return cls(scan_dir, **{k: d[k] for k in keys if k in d}, already_done=already_done)

    def line(self) -> str:
        """The one-line summary a person reads at the end."""
        if self.already_done:
            return (
                f"{self.scan_dir} is already imported ({self.frames_imported} frames); nothing done"
            )
        skipped = f"{self.frames_skipped} skipped"
        if self.skipped_by_reason:
            skipped += ": " + ", ".join(
                f"{n} {k}" for k, n in sorted(self.skipped_by_reason.items())
            )
        extent = " x ".join(f"{e:.2f}" for e in self.extent_m) or "-"
        return (
            f"imported {self.scan_dir.name} ({self.layout}): {self.frames_imported} frames "
            f"({skipped}); fused {self.fused_points} points ({self.coarse_points} coarse), "
            f"extent {extent} m, {self.seconds:.1f} s -> {self.scan_dir}"
        )


def write_json(path: Path, data: dict) -> None:
    atomic_write_bytes(path, (json.dumps(data, indent=1) + "\n").encode("utf-8"))


def read_finished(scan_dir: Path) -> dict | None:
    """The `import.json` of a complete import, or None."""
    marker = scan_dir / MARKER
    if not marker.is_file():
        return None
    done = read_json_or_none(marker)
    if done is None:
        log.warning("%s is unreadable; the import will be redone", marker)
    return done


def owned_names(scan_id: str) -> set[str]:
    """Everything an import writes into its scan folder."""
    return {
        *FRAME_DIRS,
        MARKER,
        f"{scan_id}.txt",
        f"{scan_id}_vh_clean.ply",
        f"{scan_id}_vh_clean_2.ply",
    }


def prepare_scan_dir(scan_dir: Path, source: Path) -> None:
    """Make `scan_dir` an empty folder, clearing a previous (partial or complete) import.

    Refuses to touch a folder holding anything an import would not have written, or the source.
    """
    scan_dir, source = scan_dir.resolve(), source.resolve()
    if scan_dir == source or scan_dir in source.parents:
        raise InputError(f"output scan folder {scan_dir} would contain the source {source}")
    if scan_dir.exists():
        foreign = [
            p.name
            for p in scan_dir.iterdir()
            if p.name not in owned_names(scan_dir.name) and not p.name.startswith(".")
        ]
        if foreign:
            raise OutputExistsError(
                f"{scan_dir} exists and holds files an import does not write ({sorted(foreign)[:5]}); "
                "refusing to clear it — choose another --out or --scan-id"
            )
        shutil.rmtree(scan_dir)
    scan_dir.mkdir(parents=True)
