"""ScanNet's official split lists (`scannetv2_{train,val,test}.txt`) and scan / scene names."""

from __future__ import annotations

import re
from collections.abc import Iterable
from pathlib import Path

from cgisnet.io.errors import FormatError
from cgisnet.io.jsonio import write_if_changed

SPLITS: tuple[str, ...] = ("train", "val", "test")

# Where ScanNet checkouts keep the lists: the task data, the official code's `tools/` path and the
# CGiS-Net README's `views/` path.
SPLIT_SUBDIRS: tuple[str, ...] = (
    ".",
    "Tasks/Benchmark",
    "tools/Tasks/Benchmark",
    "views/Tasks/Benchmark",
)

_SCANNET_SCAN = re.compile(r"^(scene\d{4})_\d{2}$")
_TRAILING_SCAN_NUMBER = re.compile(r"^(.+)_\d{2}$")


def split_file_name(split: str) -> str:
    """`train` → `scannetv2_train.txt`."""
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; expected one of {SPLITS}")
    return f"scannetv2_{split}.txt"


def read_split(path: str | Path) -> list[str]:
    """Scan ids of a split file, in file order (blank lines and surrounding spaces dropped)."""
    path = Path(path)
    ids = []
    for line_no, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        name = line.strip()
        if not name:
            continue
        if any(ch.isspace() for ch in name) or "/" in name:
            raise FormatError(path, f"line {line_no}", "one scan id per line", repr(line))
        ids.append(name)
    return ids


def write_split(path: str | Path, scan_ids: Iterable[str]) -> None:
    """Write a split file, one scan id per line."""
    ids = list(scan_ids)
    for name in ids:
        if not name or any(ch.isspace() for ch in name):
            raise ValueError(f"scan ids may not be empty or contain whitespace: {name!r}")
    write_if_changed(path, "".join(f"{name}\n" for name in ids).encode())  # keeps the mtime


def find_split_files(root: str | Path) -> dict[str, Path]:
    """The split files under `root` (first hit per split across SPLIT_SUBDIRS); absent ones omitted."""
    root = Path(root)
    found: dict[str, Path] = {}
    for split in SPLITS:
        for sub in SPLIT_SUBDIRS:
            candidate = root / sub / split_file_name(split)
            if candidate.is_file():
                found[split] = candidate
                break
    return found


def scene_id_of(scan_id: str) -> str:
    """The room a scan is of: `scene0123_01` → `scene0123`; `office_00` → `office`; else the name."""
    m = _SCANNET_SCAN.match(scan_id) or _TRAILING_SCAN_NUMBER.match(scan_id)
    return m.group(1) if m else scan_id
