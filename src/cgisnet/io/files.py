"""Files opened for reading: a regular file of a plausible size, or a `FormatError` naming it.

A path the user gives, or an artifact lists, may be a symlink to `/dev/zero`, a FIFO (whose
`open` waits forever for a writer), a folder or a file far larger than its format allows. Every
reader of the project's own formats opens through `read_regular_bytes` / `check_regular`, so such
a file is refused before a byte is read: the file is opened without blocking (a FIFO then opens
at once), `fstat`-ed, and read only when it is a regular file within `max_bytes`.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

from cgisnet.io.errors import FormatError, MissingInputError, OutputExistsError

_KINDS = (
    (stat.S_ISDIR, "a folder"),
    (stat.S_ISFIFO, "a FIFO (named pipe)"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)


def _kind(mode: int) -> str:
    return next((name for test, name in _KINDS if test(mode)), "not a regular file")


def _size_words(n: int) -> str:
    return f"{n:,} bytes"


def _open_checked(path: Path, what: str, max_bytes: int | None) -> tuple[int, int]:
    """(fd, size) of a regular file no larger than `max_bytes`; the caller closes fd."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0))
    except FileNotFoundError:
        raise MissingInputError(f"{path}: no such file ({what})") from None
    except IsADirectoryError:
        raise FormatError(path, "file", what, "a folder") from None
    except OSError as exc:
        raise FormatError(path, "file", f"a readable file ({what})", exc.strerror) from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise FormatError(path, "file", f"a regular file ({what})", _kind(st.st_mode))
        if max_bytes is not None and st.st_size > max_bytes:
            raise FormatError(
                path, "size", f"at most {_size_words(max_bytes)} ({what})", _size_words(st.st_size)
            )
    except BaseException:
        os.close(fd)
        raise
    return fd, st.st_size


def check_regular(path: str | Path, what: str, max_bytes: int | None = None) -> int:
    """The size of `path` if it is a regular file within `max_bytes`, else the error."""
    fd, size = _open_checked(Path(path), what, max_bytes)
    os.close(fd)
    return size


def read_regular_bytes(path: str | Path, what: str, max_bytes: int | None = None) -> bytes:
    """The bytes of `path`, once it is known to be a regular file within `max_bytes`."""
    path = Path(path)
    fd, _ = _open_checked(path, what, max_bytes)
    with os.fdopen(fd, "rb") as f:
        data = f.read() if max_bytes is None else f.read(max_bytes + 1)
    if max_bytes is not None and len(data) > max_bytes:  # grew while being read
        raise FormatError(path, "size", f"at most {_size_words(max_bytes)} ({what})", "more")
    return data


def read_regular_text(path: str | Path, what: str, max_bytes: int | None = None) -> str:
    """`read_regular_bytes` decoded as UTF-8 (a FormatError names a bad byte)."""
    data = read_regular_bytes(path, what, max_bytes)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise FormatError(path, "content", f"UTF-8 text ({what})", str(exc)) from None


def refuse_symlinks(folder: str | Path, option: str = "--out") -> None:
    """Refuse an output folder holding a symlink anywhere inside it (naming the first): a write
    or an `--overwrite` through it would land outside the folder (in the input scans, say).
    The folder itself may be a link; nothing the tools write is one."""
    folder = Path(folder)
    if not folder.is_dir():
        return
    for parent, dirs, files in os.walk(folder, followlinks=False):
        for name in sorted([*dirs, *files]):
            path = Path(parent) / name
            if path.is_symlink():
                raise OutputExistsError(
                    f"{option} {folder}: {path} is a symlink (to {os.readlink(path)}); writing "
                    f"through it would leave {option}: remove it, or choose another {option}"
                )
