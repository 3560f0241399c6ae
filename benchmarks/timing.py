"""Timing helpers shared by the benchmark scripts (run as `python benchmarks/NAME.py`, so this
folder is on `sys.path`)."""

from __future__ import annotations

import time
from collections.abc import Callable


def best_of(fn: Callable[[], object], repeats: int, warm_up: bool = True) -> float:
    """The fastest of `repeats` timed calls of `fn`, in seconds (after one untimed call when
    `warm_up`: the first call pays one-off set-up such as allocations and kernel selection)."""
    if warm_up:
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)
