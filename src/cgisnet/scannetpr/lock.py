"""One build at a time per output folder: `flock` on `<out>/.build.lock`.

A build takes the folder's lock exclusively, so a second build of the same folder is refused with
the holder's pid. Shards of one build (`--shard i/n`, e.g. on a cluster's shared disk) share the
folder's lock and each takes its own `.build.shard-<i>-of-<n>.lock` exclusively: shards run side by
side, but never two copies of one shard, nor shards cut another way (their scans would overlap),
nor a whole build beside them.

A lock belongs to the open file, not to a process: the build's worker processes hold copies of the
descriptors (`io.workers`), so the folder stays locked until the build *and* every worker it
started are gone. A re-run after `kill -9` therefore never races a worker still writing. Lock
files hold their holder's pid and are removed by their last holder (a killed build leaves them
behind, unlocked: the next build takes them over).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from cgisnet.io.errors import OutputExistsError
from cgisnet.io.folder_lock import Held as _Held
from cgisnet.io.folder_lock import pid_in as _pid_in
from cgisnet.io.folder_lock import release as _release
from cgisnet.io.folder_lock import take as _take
from cgisnet.io.layout import BuildLayout


class BuildLockedError(OutputExistsError):
    """Another build (or a worker it left running) holds the output folder."""


_SHARD_FILE = re.compile(r"\.build\.shard-(\d+)-of-(\d+)\.lock")


class BuildLock:
    """`with BuildLock(out, shard):` holds the output folder for one build (or one shard of it),
    or raises BuildLockedError naming the holder."""

    def __init__(self, out: str | Path, shard: tuple[int, int] = (0, 1)) -> None:
        self.out = Path(out)
        self.shard = shard
        self.held: list[_Held] = []

    @property
    def fds(self) -> list[int]:
        """The descriptors to hand to worker processes."""
        return [h.fd for h in self.held]

    def __enter__(self) -> BuildLock:
        try:
            self._acquire()
        except BaseException:
            self.release()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.release()

    def release(self) -> None:
        while self.held:
            _release(self.held.pop())

    def _refuse(self, holder: str) -> BuildLockedError:
        what = (
            "--out" if self.shard[1] == 1 else f"--shard {self.shard[0]}/{self.shard[1]} of --out"
        )
        return BuildLockedError(
            f"{what} {self.out} is being built by {holder}; wait for it to end or choose "
            "another --out"
        )

    def _acquire(self) -> None:
        folder = BuildLayout(self.out).lock
        i, n = self.shard
        held = _take(folder, exclusive=n == 1)
        if held is None:
            raise self._refuse(self._folder_holder(folder))
        self.held.append(held)
        if n == 1:
            return
        path = self.out / f".build.shard-{i}-of-{n}.lock"
        held = _take(path, exclusive=True)
        if held is None:
            raise self._refuse(f"another copy of this shard, {_pid_in(path)}")
        self.held.append(held)
        self._refuse_other_cuts(n)

    def _running_shards(self) -> list[tuple[Path, int, int]]:
        """The shard lock files of this folder that a running build holds (besides ours)."""
        mine = {h.path for h in self.held}
        running = []
        for path in sorted(self.out.glob(".build.shard-*.lock")):
            match = _SHARD_FILE.fullmatch(path.name)
            if match is None or path in mine:
                continue
            probe = _take(path, exclusive=False)
            if probe is None:
                running.append((path, int(match[1]), int(match[2])))
            else:
                os.close(probe.fd)  # not held: left by a killed build
        return running

    def _refuse_other_cuts(self, n: int) -> None:
        for path, j, m in self._running_shards():
            if m != n:
                raise self._refuse(
                    f"shard {j}/{m} ({_pid_in(path)}): shards of another cut overlap"
                )

    def _folder_holder(self, folder: Path) -> str:
        probe = _take(folder, exclusive=False)
        if probe is None:  # held exclusively: one whole build
            return f"another `cgisnet build`, {_pid_in(folder)}"
        os.close(probe.fd)
        shards = [f"shard {j}/{m} ({_pid_in(p)})" for p, j, m in self._running_shards()]
        return "sharded builds: " + (", ".join(shards) or "pids unknown")
