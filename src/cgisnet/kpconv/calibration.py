"""Calibration of the KPConv input: neighbour limits (90 % untouched rule) and the batch point budget.

Neighbour limits (docs/paper.md A.7, `calibration(..., untouched_ratio=0.9)`): histogram the uncapped
neighbourhood sizes of every level over sample clouds, then take per level the smallest size n
whose cumulative count reaches `untouched_ratio` of all neighbourhoods — so at least 90 % of them
are never cut. The official histogram drops sizes ≥ `hist_n`; here they go to the last bin, so
they still count in the total (the result differs only when > 10 % exceed `hist_n`).

Batch point budget: the official worker adds clouds to a batch until the running point total
exceeds a limit (the crossing cloud included), and a P-controller tunes that limit so the mean batch
holds `batch_num` clouds. Here the same packing rule is simulated on the cloud sizes and the limit is
found by bisection — deterministic, no loader passes. `PointBudgetBatchSampler` applies the rule in
a DataLoader so the collate (pyramid, neighbours) runs in its workers.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Iterator
from dataclasses import replace

import numpy as np
import torch

from cgisnet.kpconv.pyramid import PyramidConfig, cloud_pyramid, neighbor_counts

logger = logging.getLogger(__name__)


def default_hist_bins(deform_radius: float = 6.0) -> int:
    """ceil(4/3·π·(deform_radius + 1)³) — the official upper bound on neighbourhood size (1437)."""
    return math.ceil(4.0 / 3.0 * math.pi * (deform_radius + 1.0) ** 3)


class NeighborHistogram:
    """Picklable collate_fn: a list of clouds → (L, hist_n) int64 histogram of uncapped sizes.

    Items are `xyz` arrays or tuples whose first element is xyz. Use it in a DataLoader to compute
    the pyramids in worker processes.
    """

    def __init__(self, cfg: PyramidConfig, hist_n: int | None = None, seed: int = 0) -> None:
        self.cfg = replace(cfg, neighbor_limits=None)
        self.hist_n = default_hist_bins(cfg.deform_radius) if hist_n is None else int(hist_n)
        self.seed = seed

    def __call__(self, items: Iterable) -> np.ndarray:
        hist = np.zeros((self.cfg.num_levels, self.hist_n), np.int64)
        rng = np.random.default_rng(self.seed) if self.cfg.random_grid_rotation else None
        for item in items:
            xyz = item[0] if isinstance(item, (tuple, list)) else item
            levels = cloud_pyramid(np.asarray(xyz, np.float32), self.cfg, rng)
            for level, pts in enumerate(levels):
                counts = neighbor_counts(pts, pts, self.cfg.neighbor_radius_m(level))
                hist[level] += np.bincount(
                    np.minimum(counts, self.hist_n - 1), minlength=self.hist_n
                )
        return hist


def limits_from_histogram(hist: np.ndarray, untouched_ratio: float = 0.9) -> tuple[int, ...]:
    """Per level, the number of bins whose cumulative count stays below `untouched_ratio`·total."""
    if not 0.0 < untouched_ratio <= 1.0:
        raise ValueError(f"untouched_ratio must be in (0, 1], got {untouched_ratio}")
    cumsum = np.cumsum(np.asarray(hist, np.int64), axis=1)
    below = cumsum < untouched_ratio * cumsum[:, -1:]
    return tuple(int(v) for v in below.sum(axis=1))


def calibrate_neighbor_limits(
    clouds: Iterable,
    cfg: PyramidConfig,
    untouched_ratio: float = 0.9,
    hist_n: int | None = None,
    num_workers: int = 0,
) -> tuple[int, ...]:
    """Neighbour limits for `cfg` from sample clouds (an iterable of xyz or a torch Dataset).

    With a Dataset and `num_workers > 0`, the pyramids are computed in DataLoader workers.
    """
    histogram = NeighborHistogram(cfg, hist_n)
    total = np.zeros((cfg.num_levels, histogram.hist_n), np.int64)
    if isinstance(clouds, torch.utils.data.Dataset) and num_workers > 0:
        loader = torch.utils.data.DataLoader(
            clouds, batch_size=1, num_workers=num_workers, collate_fn=histogram
        )
        parts: Iterable[np.ndarray] = iter(loader)
    else:
        parts = (histogram([c]) for c in clouds)
    for part in parts:
        total += np.asarray(part, np.int64)
    if total[0].sum() == 0:
        raise ValueError("no clouds to calibrate the neighbour limits on")
    limits = limits_from_histogram(total, untouched_ratio)
    logger.info("neighbour limits (%.0f%% untouched): %s", 100 * untouched_ratio, limits)
    return limits


def point_budget_batches(sizes: np.ndarray, limit: float) -> list[np.ndarray]:
    """Split clouds (in the given order) into batches by the official rule: add clouds until the
    running point total exceeds `limit`; the crossing cloud is included, so a batch is never empty."""
    sizes = np.asarray(sizes, np.int64)
    cumsum = np.cumsum(sizes)
    batches, start, before = [], 0, 0
    while start < len(sizes):
        # First index whose running total (from `start`) exceeds the limit.
        stop = int(np.searchsorted(cumsum, before + limit, side="right")) + 1
        stop = min(max(stop, start + 1), len(sizes))
        batches.append(np.arange(start, stop))
        before = int(cumsum[stop - 1])
        start = stop
    return batches


def mean_clouds_per_batch(sizes: np.ndarray, limit: float) -> float:
    """Mean batch size (clouds) of `point_budget_batches(sizes, limit)`."""
    return len(sizes) / max(len(point_budget_batches(sizes, limit)), 1)


def calibrate_batch_limit(
    sizes: np.ndarray, target_clouds: float, seed: int = 0, num_epochs: int = 4
) -> int:
    """Point budget whose mean batch holds `target_clouds` clouds (sizes after the point cap).

    The clouds are visited in `num_epochs` seeded random orders (as a shuffling sampler would);
    the budget is found by bisection on the mean batch size, which grows with the budget (up to
    small non-monotone steps of the greedy packing), so the result's mean is at or just above it.
    """
    sizes = np.asarray(sizes, np.int64)
    if len(sizes) == 0 or target_clouds < 1:
        raise ValueError("need cloud sizes and a target of at least one cloud per batch")
    rng = np.random.default_rng(seed)
    order = np.concatenate([rng.permutation(len(sizes)) for _ in range(num_epochs)])
    seq = sizes[order]
    lo, hi = 0, int(seq.sum())
    while lo < hi:
        mid = (lo + hi) // 2
        if mean_clouds_per_batch(seq, mid) >= target_clouds:
            hi = mid
        else:
            lo = mid + 1
    logger.info("batch point budget %d for %.1f clouds per batch", lo, target_clouds)
    return lo


def calibrate_max_in_points(sizes: np.ndarray, untouched_ratio: float = 0.8) -> int:
    """Stage-1 point cap: the `untouched_ratio` percentile of cloud sizes (official calib_max_in)."""
    return int(np.percentile(np.asarray(sizes), 100.0 * untouched_ratio))


class PointBudgetBatchSampler(torch.utils.data.Sampler[list[int]]):
    """Batches of dataset indices packed by `point_budget_batches` over a seeded shuffle.

    `DataLoader(ds, batch_sampler=PointBudgetBatchSampler(sizes, limit), collate_fn=...)`: the
    collate then runs in the workers. The epoch counter advances at each iteration.
    """

    def __init__(self, sizes: np.ndarray, limit: float, shuffle: bool = True, seed: int = 0):
        self.sizes = np.asarray(sizes, np.int64)
        self.limit, self.shuffle, self.seed, self.epoch = float(limit), shuffle, seed, 0

    def _batches(self) -> list[np.ndarray]:
        order = np.arange(len(self.sizes))
        if self.shuffle:
            order = np.random.default_rng([self.seed, self.epoch]).permutation(len(self.sizes))
        return [order[b] for b in point_budget_batches(self.sizes[order], self.limit)]

    def __iter__(self) -> Iterator[list[int]]:
        batches = self._batches()
        self.epoch += 1
        return iter([b.tolist() for b in batches])

    def __len__(self) -> int:
        return len(self._batches())
