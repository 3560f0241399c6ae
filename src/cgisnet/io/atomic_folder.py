"""Replace a whole folder atomically, and recover after a crash mid-replace.

A folder `F` (e.g. a saved place database) is never edited in place. A save:

1. writes every file into the sibling `.F.new/` (a stale one from an earlier crash is removed
   first), fsyncs each file and writes the folder's *completion marker* (the manifest) last;
2. if `F` exists, renames it to `.F.old/`;
3. renames `.F.new/` to `F`;
4. removes `.F.old/`.

Each rename is atomic (same parent folder), so after a crash at any point the disk holds one of:

- during 1: `F` (old, intact) + a partial `.F.new/`  → `F` is the answer; the partial one is junk;
- after 2:  no `F`, `.F.old/` + a complete `.F.new/` → the new one (finish the swap);
- after 3:  `F` (new) + a stale `.F.old/`             → `F` is the answer; the stale one is junk.

`resolve_folder(F, is_complete)` applies these rules on load: if `F` is missing it promotes a
complete `.F.new/` (else `.F.old/`) into place, so a reader always sees either the old or the new
folder, never a mix. One writer at a time is assumed (no locking); a reader that meets `F`
missing mid-swap promotes the writer's complete `.F.new/`, which the writer then accepts.
"""

from __future__ import annotations

import logging
import os
import shutil
from collections.abc import Callable
from pathlib import Path

from cgisnet.io.errors import MissingInputError, OutputExistsError

log = logging.getLogger(__name__)

# Names of the points at which `replace_folder` can be told to stop, as if the process died there
# (used by the tests to reproduce every crash state).
CRASH_POINTS = ("writing", "written", "old_moved", "new_moved")


def sibling(folder: Path, role: str) -> Path:
    """`.F.new` or `.F.old` beside folder `F`."""
    return folder.parent / f".{folder.name}.{role}"


def fsync_path(path: Path) -> None:
    """Flush a file or folder entry to disk (best effort for folders on odd filesystems)."""
    flags = os.O_RDONLY | (os.O_DIRECTORY if path.is_dir() else 0)
    try:
        fd = os.open(path, flags)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def replace_folder(
    folder: str | Path,
    write_contents: Callable[[Path, Callable[[], None]], None],
    is_ours: Callable[[Path], bool],
    _stop_at: str | None = None,
) -> None:
    """Replace `folder` by what `write_contents(tmp_folder, checkpoint)` writes, atomically.

    `write_contents` must write its completion marker last; it may call `checkpoint()` once
    part-way, which is where the crash point "writing" stops. `is_ours(F)` says whether an existing
    `F` is a folder this code wrote (anything else is an OutputExistsError rather than replaced,
    so a user's unrelated folder is never deleted). `_stop_at` (tests only) returns at one of
    CRASH_POINTS without cleaning up, leaving exactly the state a killed process would leave.
    """
    folder = Path(folder)
    new, old = sibling(folder, "new"), sibling(folder, "old")
    if folder.exists() and not (folder.is_dir() and (is_ours(folder) or not any(folder.iterdir()))):
        raise OutputExistsError(
            f"{folder} exists and is not a folder written by this program (not replaced; "
            "choose another path or remove it)"
        )
    folder.parent.mkdir(parents=True, exist_ok=True)
    if new.exists():
        shutil.rmtree(new)
    new.mkdir()

    class _Stop(Exception):
        pass

    def checkpoint() -> None:
        if _stop_at == "writing":
            raise _Stop

    try:
        write_contents(new, checkpoint)
    except _Stop:
        return
    except BaseException:
        shutil.rmtree(new, ignore_errors=True)
        raise
    fsync_path(new)
    if _stop_at == "written":
        return
    if folder.exists():
        if old.exists():
            shutil.rmtree(old)
        os.rename(folder, old)
    if _stop_at == "old_moved":
        return
    try:
        os.rename(new, folder)
    except FileNotFoundError:
        # A reader found `folder` missing and promoted our complete `.F.new` itself.
        if not folder.is_dir():
            raise
    fsync_path(folder.parent)
    if _stop_at == "new_moved":
        return
    if old.exists():
        shutil.rmtree(old)


def resolve_folder(folder: str | Path, is_complete: Callable[[Path], bool]) -> Path:
    """The folder to read `folder` from, after finishing or undoing an interrupted replace.

    Returns `folder` itself when it exists (leftover siblings are left for the next save to
    remove). When it is missing, a complete `.F.new/` is renamed into place (the save had got past
    writing), else a complete `.F.old/` is renamed back; if the rename is impossible (read-only
    disk) the sibling itself is returned. Raises MissingInputError (a FileNotFoundError) when there
    is nothing to read.
    """
    folder = Path(folder)
    for _ in range(3):  # a live writer may move things between our looks: look again
        if folder.exists():
            return folder
        for role in ("new", "old"):
            candidate = sibling(folder, role)
            if not (candidate.is_dir() and is_complete(candidate)):
                continue
            log.warning(
                "%s is missing: recovering it from %s (an interrupted save)", folder, candidate
            )
            try:
                os.rename(candidate, folder)
            except OSError as exc:
                if folder.exists():  # the writer (or another reader) got there first
                    return folder
                log.warning("could not rename %s into place (%s); reading it there", candidate, exc)
                return candidate
            return folder
    raise MissingInputError(f"{folder}: no such database folder (nor an interrupted save of one)")
