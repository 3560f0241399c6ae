"""The label set of keyframe clouds: NYU40 ids restricted to the ScanNet-20 benchmark classes.

A cloud's `label` is an NYU40 id in `BENCHMARK_NYU40_IDS`, or 0 (ignored / unlabelled). Stage 1
trains on the index in that sorted set (0…19), -1 for ignored (docs/paper.md B.1).
"""

from __future__ import annotations

import numpy as np

BENCHMARK_NYU40_IDS: tuple[int, ...] = (
    1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 14, 16, 24, 28, 33, 34, 36, 39,
)  # fmt: skip
BENCHMARK_CLASS_NAMES: tuple[str, ...] = (
    "wall", "floor", "cabinet", "bed", "chair", "sofa", "table", "door", "window", "bookshelf",
    "picture", "counter", "desk", "curtain", "refrigerator", "shower curtain", "toilet", "sink",
    "bathtub", "otherfurniture",
)  # fmt: skip
IGNORED_LABEL = 0
NUM_NYU40 = 40

# Lookup tables over NYU40 ids 0..40: id -> itself if in the 20-set else 0; id -> index or -1.
_TO_BENCHMARK = np.zeros(NUM_NYU40 + 1, np.int64)
_TO_BENCHMARK[list(BENCHMARK_NYU40_IDS)] = BENCHMARK_NYU40_IDS
_TO_INDEX = np.full(NUM_NYU40 + 1, -1, np.int64)
_TO_INDEX[list(BENCHMARK_NYU40_IDS)] = np.arange(len(BENCHMARK_NYU40_IDS))


def _lookup(table: np.ndarray, nyu40: np.ndarray, outside: int) -> np.ndarray:
    ids = np.asarray(nyu40).astype(np.int64)
    inside = (ids >= 0) & (ids <= NUM_NYU40)
    return np.where(inside, table[np.where(inside, ids, 0)], outside)


def to_benchmark_nyu40(nyu40: np.ndarray) -> np.ndarray:
    """NYU40 ids (any shape) with every id outside the ScanNet-20 set replaced by 0 (int64)."""
    return _lookup(_TO_BENCHMARK, nyu40, IGNORED_LABEL)


def benchmark_index(nyu40: np.ndarray) -> np.ndarray:
    """Training target per NYU40 id: 0..19 = index in the sorted 20-set, -1 = ignored (int64)."""
    return _lookup(_TO_INDEX, nyu40, -1)
