"""Folder locks: `flock` on a lock file in the folder, holding its holder's pid (the build's
`scannetpr.lock` and `cgisnet synth`'s `FolderLock`). A lock belongs to the open file, so worker
processes holding a copy keep it; a killed holder's file is left unlocked and taken over."""

from __future__ import annotations

import fcntl
import os
from dataclasses import dataclass
from pathlib import Path

from cgisnet.io.errors import OutputExistsError


@dataclass
class Held:
    path: Path
    fd: int
    exclusive: bool


def take(path: Path, exclusive: bool) -> Held | None:
    """Lock `path` (created if need be) without waiting; None when someone else holds it."""
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, (fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH) | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            return None
        if _same_file(path, fd):
            break
        os.close(fd)  # the last holder removed the file between our open and flock: again
    if exclusive:
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
    return Held(path, fd, exclusive)


def _same_file(path: Path, fd: int) -> bool:
    try:
        return os.stat(path).st_ino == os.fstat(fd).st_ino
    except FileNotFoundError:
        return False


def release(held: Held) -> None:
    """Unlock; the last holder removes the file (while holding it exclusively, so no one locks a
    file that is being removed)."""
    if not held.exclusive:
        try:
            fcntl.flock(held.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            held.exclusive = True
        except BlockingIOError:  # other shards still hold it: the last one removes it
            pass
    try:
        if held.exclusive:
            held.path.unlink(missing_ok=True)
    finally:
        os.close(held.fd)


def pid_in(path: Path) -> str:
    """Who a lock file names, and whether that process still runs."""
    try:
        text = path.read_text().strip()
    except OSError:
        text = ""
    if not text.isdigit():
        return "pid unknown"
    try:
        os.kill(int(text), 0)
    except ProcessLookupError:
        return f"pid {text}, which has exited: a worker process it started still holds the lock"
    except PermissionError:
        pass
    return f"pid {text}"


class FolderLock:
    """`with FolderLock(lock_file, what):` one writer of a folder at a time; a second is refused
    with an OutputExistsError naming the holder's pid."""

    def __init__(self, lock_file: str | Path, what: str) -> None:
        self.path, self.what, self.held = Path(lock_file), what, None

    def __enter__(self) -> FolderLock:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.held = take(self.path, exclusive=True)
        if self.held is None:
            raise OutputExistsError(
                f"{self.path.parent} is being written by another {self.what}, "
                f"{pid_in(self.path)}; wait for it to end or choose another folder"
            )
        return self

    def __exit__(self, *exc) -> None:
        if self.held is not None:
            release(self.held)
            self.held = None
