"""Neighbour-limit calibration (90 % untouched) and the batch point budget vs plain loops."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from cgisnet.kpconv.calibration import (
    PointBudgetBatchSampler,
    calibrate_batch_limit,
    calibrate_max_in_points,
    calibrate_neighbor_limits,
    default_hist_bins,
    limits_from_histogram,
    mean_clouds_per_batch,
    point_budget_batches,
)
from cgisnet.kpconv.pyramid import PyramidConfig, cloud_pyramid, neighbor_counts


def loop_limit(counts: list[int], ratio: float) -> int:
    """Smallest n such that at least `ratio` of the neighbourhoods have ≤ n neighbours."""
    n = 0
    while sum(c <= n for c in counts) < ratio * len(counts):
        n += 1
    return n


def test_limits_from_histogram_matches_loop():
    rng = np.random.default_rng(0)
    counts = [rng.integers(0, 40, 500).tolist(), rng.poisson(12, 300).tolist()]
    hist = np.stack([np.bincount(c, minlength=64)[:64] for c in counts])
    for ratio in (0.5, 0.9, 1.0):
        assert limits_from_histogram(hist, ratio) == tuple(loop_limit(c, ratio) for c in counts)


def test_calibrated_limits_leave_ninety_percent_untouched():
    rng = np.random.default_rng(1)
    clouds = [(rng.uniform(0, 1, (400, 3)) * [1, 1, 0.05]).astype(np.float32) for _ in range(3)]
    cfg = PyramidConfig(num_levels=2, deformable_levels=(False, True), deformable_pools=(False,))
    limits = calibrate_neighbor_limits(clouds, cfg, untouched_ratio=0.9)
    for level in range(2):
        counts = np.concatenate(
            [
                neighbor_counts(lv[level], lv[level], cfg.neighbor_radius_m(level))
                for lv in (cloud_pyramid(c, cfg) for c in clouds)
            ]
        )
        assert limits[level] == loop_limit(counts.tolist(), 0.9)
        assert np.mean(counts <= limits[level]) >= 0.9
        assert np.mean(counts <= limits[level] - 1) < 0.9
    assert default_hist_bins(6.0) == 1437


class CloudList(torch.utils.data.Dataset):
    def __init__(self, clouds):
        self.clouds = clouds

    def __len__(self):
        return len(self.clouds)

    def __getitem__(self, i):
        return self.clouds[i], np.ones((len(self.clouds[i]), 1), np.float32)


def test_calibration_in_dataloader_workers_gives_the_same_limits():
    rng = np.random.default_rng(5)
    clouds = [(rng.uniform(0, 1, (300, 3)) * [1, 1, 0.05]).astype(np.float32) for _ in range(3)]
    cfg = PyramidConfig(num_levels=2, deformable_levels=(False, True), deformable_pools=(False,))
    in_process = calibrate_neighbor_limits(clouds, cfg)
    assert calibrate_neighbor_limits(CloudList(clouds), cfg, num_workers=1) == in_process


def loop_batches(sizes, limit):
    batches, current, total = [], [], 0
    for i, n in enumerate(sizes):
        current.append(i)
        total += n
        if total > limit:
            batches.append(current)
            current, total = [], 0
    if current:
        batches.append(current)
    return batches


def test_point_budget_batches_match_the_official_rule():
    rng = np.random.default_rng(2)
    sizes = rng.integers(100, 9000, 200)
    for limit in (0, 5000, 20000, 10**7):
        got = [b.tolist() for b in point_budget_batches(sizes, limit)]
        assert got == loop_batches(sizes.tolist(), limit)


def test_batch_limit_reaches_the_target_mean():
    rng = np.random.default_rng(3)
    sizes = rng.integers(2000, 9000, 300)
    limit = calibrate_batch_limit(sizes, target_clouds=8, seed=0)
    order = np.concatenate([np.random.default_rng(0).permutation(300) for _ in range(4)])
    assert 8 <= mean_clouds_per_batch(sizes[order], limit) < 8.2
    assert mean_clouds_per_batch(sizes[order], 0.97 * limit) < 8
    assert 6 * 2000 < limit < 8 * 9000
    assert calibrate_max_in_points(np.arange(1, 101), 0.8) == 80
    with pytest.raises(ValueError):
        calibrate_batch_limit(sizes, target_clouds=0)


def test_budget_sampler_covers_every_cloud_once_per_epoch():
    sizes = np.random.default_rng(4).integers(10, 100, 57)
    sampler = PointBudgetBatchSampler(sizes, limit=200, seed=1)
    first, second = list(sampler), list(sampler)
    for epoch in (first, second):
        assert sorted(i for b in epoch for i in b) == list(range(57))
        for b in epoch:
            assert sizes[b[:-1]].sum() <= 200  # only the last cloud crosses the budget
    assert first != second  # reshuffled per epoch
