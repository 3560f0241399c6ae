"""Worker processes that die with the process that started them, and may hold its descriptors.

A `kill -9` of a command leaves its pool's workers running unless they notice, and a re-run then
races them over the same files. On Linux the kernel kills a worker when its parent dies
(`prctl(PR_SET_PDEATHSIG, SIGKILL)`); everywhere a watchdog thread exits a worker whose parent is
gone. A worker can also hold duplicates of some of the parent's descriptors for its whole life (the
builder's lock files: the folder stays locked until the last worker has exited).
"""

from __future__ import annotations

import ctypes
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import reduction

PR_SET_PDEATHSIG = 1
"""From <linux/prctl.h>."""
WATCHDOG_PERIOD_S = 0.5
"""How often a worker checks that the process that started it is still its parent."""

_held_fds: list[int] = []
"""Descriptors a worker keeps open for its whole life."""


class InheritedFd:
    """A descriptor a spawned worker receives a duplicate of (the same open file, the same flock)."""

    def __init__(self, fd: int) -> None:
        self.fd = fd

    def __reduce__(self):
        # Pickled while the worker is being spawned: the spawner passes the fd to the child.
        return (_received_fd, (reduction.DupFd(self.fd),))


def _received_fd(dup) -> int:
    return dup.detach()


def worker_pool(workers: int, inherited_fds: Sequence[int] = ()) -> ProcessPoolExecutor:
    """A pool of `workers` spawned processes that die with this one and hold `inherited_fds` open."""
    # spawn: workers start clean (no inherited threads or locks from the parent)
    return ProcessPoolExecutor(
        max_workers=workers,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_start_worker,
        initargs=(os.getpid(), [InheritedFd(fd) for fd in inherited_fds]),
    )


def _start_worker(parent_pid: int, fds: list[int]) -> None:
    _held_fds.extend(fds)
    # Ctrl-C reaches the whole process group: a worker ends at once, silently (no traceback of
    # its own), and the parent alone answers it (one line, exit 130)
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    if sys.platform.startswith("linux"):
        _set_parent_death_signal(signal.SIGKILL)
    if os.getppid() != parent_pid:  # the parent died before the death signal was armed
        os._exit(1)
    threading.Thread(
        target=_watch_parent, args=(parent_pid,), name="parent-watchdog", daemon=True
    ).start()


def _set_parent_death_signal(sig: int) -> None:
    """Ask the kernel to send `sig` to this process when its parent dies (best effort)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
    except (OSError, AttributeError):  # no prctl here: the watchdog alone
        pass


def _watch_parent(parent_pid: int) -> None:
    while os.getppid() == parent_pid:
        time.sleep(WATCHDOG_PERIOD_S)
    os._exit(1)  # orphaned: the parent is gone, nothing this worker writes will be used
