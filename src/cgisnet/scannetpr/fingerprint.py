"""Input fingerprints: whether a per-scan step must be redone."""

from __future__ import annotations

import os
from pathlib import Path

from cgisnet.io.hashing import stable_hash


def tree_fingerprint(paths: list[Path]) -> str:
    """Hash of (relative path, size, mtime) of every file under the given files/folders.

    Cheap (stat only) and changes when any input is replaced or edited; used to decide whether a
    per-scan step must be redone.
    """
    entries = []
    for root in paths:
        root = Path(root)
        if root.is_file():
            st = root.stat()
            entries.append([root.name, st.st_size, st.st_mtime_ns])
            continue
        for dirpath, dirnames, filenames in os.walk(root):
            dirnames.sort()
            for name in sorted(filenames):
                full = Path(dirpath) / name
                try:
                    st = full.stat()
                except OSError:
                    continue
                entries.append([full.relative_to(root).as_posix(), st.st_size, st.st_mtime_ns])
    return stable_hash(entries)
