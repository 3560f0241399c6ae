"""A small generic training plumbing both stages can share: seeded epoch batches (sharded for
DDP), a sampler over a fixed batch list, DDP wrapping, and exact-resume checkpoints.

Exact resume rests on one rule: everything random in an epoch is a pure function of
(seed, epoch, …) — the batch order here, the per-sample draws in the datasets — and the state that
carries over between epochs (weights, optimiser, scheduler, RNG, epoch) is in the checkpoint.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from cgisnet.kpconv.calibration import point_budget_batches
from cgisnet.train.common import (
    Distributed,
    load_checkpoint,
    rng_state,
    save_checkpoint,
    set_rng_state,
)

logger = logging.getLogger(__name__)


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


def unwrap(model: nn.Module) -> nn.Module:
    """The module inside a DistributedDataParallel wrapper (or the model itself)."""
    return model.module if isinstance(model, nn.parallel.DistributedDataParallel) else model


def wrap_distributed(model: nn.Module, dist_info: Distributed, device: torch.device) -> nn.Module:
    """DistributedDataParallel around `model` when the run is distributed, else `model`."""
    if not dist_info.enabled:
        return model
    ids = [device.index] if device.type == "cuda" else None
    return nn.parallel.DistributedDataParallel(model, device_ids=ids)


def broadcast_buffers(model: nn.Module, dist_info: Distributed) -> None:
    """Copy rank 0's buffers (BatchNorm running statistics) to every rank before evaluating."""
    if dist_info.enabled:
        import torch.distributed as dist

        for buf in unwrap(model).buffers():
            dist.broadcast(buf, src=0)


def all_reduce_sum(tensor: torch.Tensor, dist_info: Distributed) -> torch.Tensor:
    """Sum of `tensor` over ranks (in place; no-op when not distributed)."""
    if dist_info.enabled:
        import torch.distributed as dist

        dist.all_reduce(tensor, op=dist.ReduceOp.SUM)
    return tensor


def training_state(
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    scheduler: Any,
    epoch: int,
    **extra: Any,
) -> dict[str, Any]:
    """What a checkpoint holds to resume exactly: weights, optimiser, scheduler, RNG, epoch."""
    return {
        "model": unwrap(model).state_dict(),
        "optimizer": optimizer.state_dict(),
        "scheduler": scheduler.state_dict(),
        "rng": rng_state(),
        "epoch": int(epoch),
        **extra,
    }


def resume_from(
    path: str | Path,
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    scheduler: Any,
    device: torch.device,
) -> dict[str, Any]:
    """Restore a `training_state` checkpoint into the given objects; returns the checkpoint."""
    state = load_checkpoint(path, map_location=device)
    for key in ("model", "optimizer", "scheduler", "rng", "epoch"):
        if key not in state:
            raise ValueError(f"{path}: {key}: expected a training checkpoint field")
    unwrap(model).load_state_dict(state["model"])
    optimizer.load_state_dict(state["optimizer"])
    scheduler.load_state_dict(state["scheduler"])
    set_rng_state(state["rng"])
    logger.info("resumed from %s after epoch %d", path, state["epoch"])
    return state


def save_training_checkpoints(
    out_dir: Path, state: dict[str, Any], is_best: bool, every: int = 0
) -> None:
    """`best.pt` when `is_best`, `epoch_XXXX.pt` every `every` epochs, then `last.pt` — last, so
    a run killed in between redoes the epoch and rewrites the same files."""
    if is_best:
        save_checkpoint(out_dir / "best.pt", state)
    if every > 0 and state["epoch"] % every == 0:
        save_checkpoint(out_dir / f"epoch_{state['epoch']:04d}.pt", state)
    save_checkpoint(out_dir / "last.pt", state)
