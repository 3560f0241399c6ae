"""The build's worker processes: they die with the build, and they hold its output lock.

A `kill -9` of the build leaves its workers behind unless they notice: on Linux the kernel kills
them when the build dies (`prctl(PR_SET_PDEATHSIG, SIGKILL)`), and everywhere a watchdog thread
exits a worker whose parent is gone. Each worker also holds copies of the build's lock descriptors
(`scannetpr.lock`), so the output folder stays locked until the last of them has exited.
"""

from __future__ import annotations

import ctypes
import multiprocessing
import os
import signal
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import reduction

PR_SET_PDEATHSIG = 1
"""From <linux/prctl.h>."""
WATCHDOG_PERIOD_S = 0.5
"""How often a worker checks that the build that started it is still its parent."""

_held_fds: list[int] = []
"""Descriptors a worker keeps open for its whole life (the build's locks)."""


class InheritedFd:
    """A descriptor a spawned worker receives a duplicate of (the same open file, the same flock)."""

    def __init__(self, fd: int) -> None:
        self.fd = fd

    def __reduce__(self):
        # Pickled while the worker is being spawned: the spawner passes the fd to the child.
        return (_received_fd, (reduction.DupFd(self.fd),))


def _received_fd(dup) -> int:
    return dup.detach()


def worker_pool(workers: int, lock_fds: list[int]) -> ProcessPoolExecutor:
    """A pool of `workers` processes that die with this one and hold `lock_fds` open."""
    # spawn: workers start clean (no inherited threads or locks from the parent)
    return ProcessPoolExecutor(
        max_workers=workers,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_start_worker,
        initargs=(os.getpid(), [InheritedFd(fd) for fd in lock_fds]),
    )


def _start_worker(parent_pid: int, lock_fds: list[int]) -> None:
    _held_fds.extend(lock_fds)
    if sys.platform.startswith("linux"):
        _set_parent_death_signal(signal.SIGKILL)
    if os.getppid() != parent_pid:  # the build died before the death signal was armed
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
    os._exit(1)  # orphaned: the build is gone, nothing this worker writes will be used
