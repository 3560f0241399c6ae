"""Atomic file writes for every step of the project: write a temp file in the destination folder,
then `os.replace` it in. A killed process therefore never leaves a half-written file under the
final name. (Whole folders: `atomic_folder`.)
"""

from __future__ import annotations

import contextlib
import errno
import os
import secrets
from collections.abc import Iterator
from pathlib import Path
from typing import IO

import numpy as np

from cgisnet.io.errors import disk_full


@contextlib.contextmanager
def atomic_open(path: str | Path, mode: str = "wb", fsync: bool = False) -> Iterator[IO]:
    """Open a temp file beside `path` (creating parent folders); on success it replaces `path`.

    `fsync` flushes the bytes to disk before the rename (checkpoints: a power cut then leaves the
    old or the new file, never an empty one)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # os.open with 0o666 (not mkstemp's 0o600) so the final file gets the usual umask permissions.
    tmp = path.parent / f".{path.name}.{secrets.token_hex(6)}.tmp"
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o666)
    try:
        encoding = None if "b" in mode else "utf-8"
        with os.fdopen(fd, mode, encoding=encoding) as f:
            yield f
            if fsync:
                f.flush()
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        if _disk_full(exc, path.parent):
            raise disk_full(path) from exc
        raise


DISK_FULL_ERRNOS = (errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC))


def _disk_full(exc: BaseException, folder: Path) -> bool:
    """Whether a failed write failed for want of space: ENOSPC / EDQUOT, or (torch's writer
    turns it into a RuntimeError) any error of a write that left no free block."""
    if isinstance(exc, OSError):
        return exc.errno in DISK_FULL_ERRNOS
    if not isinstance(exc, RuntimeError):
        return False
    try:
        st = os.statvfs(folder)
    except (OSError, AttributeError):
        return False
    return st.f_bavail == 0


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write `data` to `path` atomically."""
    with atomic_open(path, "wb") as f:
        f.write(data)


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write `text` (UTF-8) to `path` atomically."""
    with atomic_open(path, "w") as f:
        f.write(text)


def atomic_save_npy(path: str | Path, array: np.ndarray) -> Path:
    """Write one array as `.npy` atomically (flushed to disk: it is a resumable unit of work)."""
    with atomic_open(path, "wb", fsync=True) as f:
        np.save(f, array)
    return Path(path)


def atomic_save_png(fig, path: str | Path, dpi: float | None = None) -> Path:
    """Save a matplotlib figure as a PNG atomically (the caller closes a pyplot figure)."""
    path = Path(path)
    with atomic_open(path, "wb") as f:
        fig.savefig(f, format="png", dpi="figure" if dpi is None else dpi)
    return path
