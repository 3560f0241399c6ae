"""Stable hashes: of JSON-able objects, of files, and seeds derived from names.

Never Python's `hash()`, which differs between processes: every value here is the same on every
run and machine.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any


def stable_hash(obj: Any) -> str:
    """Short hex digest of a JSON-able object (sorted keys), stable across runs and machines."""
    text = json.dumps(obj, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def file_sha256(path: str | Path) -> str:
    """Hex sha256 of a file, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def key_seed(key: str, seed: int) -> int:
    """A 64-bit seed from (seed, key): what a keyframe's seeded draws start from."""
    digest = hashlib.blake2b(f"{seed}\x00{key}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "little")
