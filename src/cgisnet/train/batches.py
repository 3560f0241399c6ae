"""Seeded epoch batches packed by the point budget (sharded for DDP), and a sampler over them.

Exact resume rests on one rule: everything random in an epoch is a pure function of
(seed, epoch, …) — the batch order here, the per-sample draws in the datasets — and the state that
carries over between epochs (weights, optimiser, scheduler, RNG, epoch) is in the checkpoint.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import torch

from cgisnet.kpconv.calibration import point_budget_batches


def epoch_batches(
    sizes: np.ndarray,
    limit: float,
    seed: int,
    epoch: int,
    steps: int | None = None,
    world_size: int = 1,
    rank: int = 0,
) -> list[list[int]]:
    """This rank's batches (dataset indices) of one epoch, packed by the point budget.

    Clouds are visited in seeded permutations (seed, epoch, k), k = 0, 1, …, each packed by
    `point_budget_batches`. `steps` = batches per rank (None = one pass over the data, cut to a
    multiple of `world_size`); rank r takes every world_size-th batch from r, so all ranks run the
    same number of steps (DDP needs it).
    """
    sizes = np.asarray(sizes, np.int64)
    if len(sizes) == 0:
        return []
    wanted = None if steps is None else steps * world_size
    batches: list[np.ndarray] = []
    k = 0
    while True:
        order = np.random.default_rng([seed, epoch, k]).permutation(len(sizes))
        batches += [order[b] for b in point_budget_batches(sizes[order], limit)]
        k += 1
        if wanted is None and len(batches) >= world_size:
            batches = batches[: len(batches) - len(batches) % world_size]
            break
        if wanted is not None and len(batches) >= wanted:
            batches = batches[:wanted]
            break
    return [b.tolist() for b in batches[rank::world_size]]


def sequential_batches(
    sizes: np.ndarray, limit: float, world_size: int = 1, rank: int = 0
) -> list[list[int]]:
    """Evaluation batches in dataset order (every cloud once), sharded over ranks."""
    batches = point_budget_batches(np.asarray(sizes, np.int64), limit) if len(sizes) else []
    return [b.tolist() for b in batches[rank::world_size]]


class BatchList(torch.utils.data.Sampler[list[int]]):
    """A batch sampler over a precomputed list of batches."""

    def __init__(self, batches: list[list[int]]) -> None:
        self.batches = batches

    def __iter__(self) -> Iterator[list[int]]:
        return iter(self.batches)

    def __len__(self) -> int:
        return len(self.batches)
