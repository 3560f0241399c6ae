"""Where a training run executes: CPU threads, seeds and RNG states, `torch.distributed`.

- `torch_threads(n)`: torch's intra-op CPU threads inside a block;
- `seed_everything`, `seed_epoch`, `rng_state` / `set_rng_state`: every global RNG a run depends
  on (Python, NumPy's legacy one, torch CPU and CUDA), seeded at each epoch boundary from
  (seed, epoch) and captured as checkpoint-safe data, so a resumed run draws — and stores — exactly
  what an uninterrupted one does;
- `init_distributed` (when launched by `torchrun`), DDP wrapping, all-reduce, buffer broadcast.
"""

from __future__ import annotations

import os
import random
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from cgisnet.io.hashing import key_seed


@contextmanager
def torch_threads(num_threads: int | None) -> Iterator[None]:
    """torch's intra-op CPU threads set to `num_threads` inside the block (None: unchanged),
    restored after it."""
    before = torch.get_num_threads()
    if num_threads is not None:
        torch.set_num_threads(num_threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def seed_everything(seed: int) -> None:
    """Seed Python, NumPy's legacy global RNG and torch (CPU and CUDA)."""
    random.seed(seed)
    np.random.seed(seed % 2**32)  # noqa: NPY002 - third-party code may use the global RNG
    torch.manual_seed(seed)


def seed_epoch(seed: int, epoch: int) -> None:
    """Seed every global RNG from (seed, epoch): called by the loop at each epoch boundary, before
    anything of the epoch draws, so what an epoch draws from them (a DataLoader's base seed, any
    third-party draw) and the states a checkpoint stores after it are a pure function of
    (seed, epoch) — the same whether the run was interrupted and resumed or not."""
    seed_everything(key_seed(f"epoch {epoch}", seed))


def rng_state() -> dict[str, Any]:
    """Every global RNG state a run depends on, as checkpoint-safe plain data and tensors."""
    kind, keys, pos, has_gauss, cached = np.random.get_state(legacy=True)  # noqa: NPY002
    state: dict[str, Any] = {
        "python": random.getstate(),
        "numpy": {
            "kind": kind,
            "keys": torch.from_numpy(keys.astype(np.int64)),
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "cached_gaussian": float(cached),
        },
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore what `rng_state` captured (a state without `numpy`, from an older checkpoint,
    leaves NumPy's global RNG as it is)."""
    random.setstate(_as_tuple(state["python"]))
    if "numpy" in state:
        n = state["numpy"]
        legacy = (
            n["kind"],
            n["keys"].numpy().astype(np.uint32),
            n["pos"],
            n["has_gauss"],
            n["cached_gaussian"],
        )
        np.random.set_state(legacy)  # noqa: NPY002
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _as_tuple(x: Any) -> Any:
    return tuple(_as_tuple(v) for v in x) if isinstance(x, list | tuple) else x


@dataclass(frozen=True)
class Distributed:
    """Where this process stands in a `torchrun` launch (rank 0 of 1 when not distributed)."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def init_distributed(device: torch.device) -> Distributed:
    """Initialise the process group when launched by torchrun (WORLD_SIZE > 1)."""
    world_size = int(os.environ.get("WORLD_SIZE", 1))
    if world_size <= 1:
        return Distributed()
    import torch.distributed as dist

    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
    return Distributed(dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", 0)))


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


def barrier(dist_info: Distributed) -> None:
    """Wait for every rank (no-op when not distributed)."""
    if dist_info.enabled:
        torch.distributed.barrier()
