"""`ScanNetRoot`: a ScanNet v2 download (`scans/`, `scans_test/`, split lists, label table)."""

from __future__ import annotations

import logging
from functools import cached_property
from pathlib import Path

from cgisnet.scannet.labels import LabelMap, find_label_map, load_label_map
from cgisnet.scannet.scan import Scan
from cgisnet.scannet.splits import SPLIT_SUBDIRS, find_split_files, read_split

log = logging.getLogger(__name__)

SCAN_FOLDERS = ("scans", "scans_test")


def is_scan_dir(path: str | Path) -> bool:
    """True if `path` looks like a scan folder: it holds `<name>.sens`, `<name>.txt`, a
    `<name>_vh_clean*.ply` mesh, or a SensReader export (pose/ folder)."""
    path = Path(path)
    if not path.is_dir():
        return False
    name = path.name
    markers = (f"{name}.sens", f"{name}.txt", f"{name}_vh_clean.ply", f"{name}_vh_clean_2.ply")
    return any((path / m).is_file() for m in markers) or (path / "pose").is_dir()


class ScanNetRoot:
    """A ScanNet v2 root folder, or any folder that directly holds scan folders."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise FileNotFoundError(f"ScanNet root not found: {self.root}")

    def __repr__(self) -> str:
        return f"ScanNetRoot({str(self.root)!r})"

    def scan_dirs(self) -> dict[str, Path]:
        """Scan id → folder, sorted by id, over `scans/*` and `scans_test/*` (or the root's own
        sub-folders when it has neither)."""
        parents = [self.root / sub for sub in SCAN_FOLDERS if (self.root / sub).is_dir()]
        found: dict[str, Path] = {}
        for parent in parents or [self.root]:
            for path in sorted(parent.iterdir()):
                if not is_scan_dir(path):
                    continue
                if path.name in found:
                    log.warning(
                        "scan %s appears in %s and %s; using the first",
                        path.name,
                        found[path.name].parent,
                        parent,
                    )
                    continue
                found[path.name] = path
        return dict(sorted(found.items()))

    def splits(self) -> dict[str, list[str]]:
        """Split name → scan ids from the official split files that exist under the root."""
        return {split: read_split(path) for split, path in find_split_files(self.root).items()}

    @cached_property
    def label_map(self) -> LabelMap | None:
        """`scannetv2-labels.combined.tsv` at the root (or beside the split files), or None."""
        found = find_label_map([self.root / sub for sub in SPLIT_SUBDIRS])
        return None if found is None else load_label_map(found)

    def scan(self, scan_id: str) -> Scan:
        """The scan `scan_id`, sharing this root's label table."""
        dirs = self.scan_dirs()
        if scan_id not in dirs:
            raise KeyError(f"{self.root}: no scan {scan_id!r} (have {len(dirs)} scans)")
        return Scan(dirs[scan_id], label_map=self.label_map)
