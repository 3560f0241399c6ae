"""Ranges the configs share: what a seed, a thread count or a grid may be (checked in each
config's `__post_init__`, so a value is refused where it is declared, naming its field)."""

from __future__ import annotations

MAX_SEED = 2**63 - 1
"""Seeds are mixed into 64-bit hashes and handed to torch / numpy: 0 .. 2^63 - 1."""
MAX_THREADS = 1024
"""More CPU threads than any machine this runs on has (100,000 made OpenMP crash)."""
MIN_GRID_M = 1e-3
"""The finest grid (metres): a millimetre. A finer one keeps every point of a scan (a 1e-30 m
grid gave clouds of 2-4 points through float underflow, and NaN losses)."""
MAX_COUNT = 2**31 - 1
"""The largest count of points, clouds or steps a config may ask for (an int32 index)."""


def check_between(name: str, value: float, low: float, high: float) -> None:
    """`low <= value <= high`, else a ValueError naming the field (NaN is refused too)."""
    if not low <= value <= high:
        raise ValueError(f"{name} must be in [{_shown(low)}, {_shown(high)}], got {value}")


def _shown(x: float) -> str:
    return str(x) if isinstance(x, int) else f"{x:g}"


def check_seed(name: str, value: int) -> None:
    if not 0 <= value <= MAX_SEED:
        raise ValueError(f"{name} must be in 0 .. 2^63 - 1, got {value}")


def check_grid(name: str, value: float) -> None:
    """A grid cell or subsampling length in metres: at least a millimetre, at most 100 m."""
    check_between(name, value, MIN_GRID_M, 100.0)
