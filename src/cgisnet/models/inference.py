"""Inference helpers every describer shares: eval mode for a while, descriptors in batches.

`eval_mode(net)` puts a network in eval mode inside a block and gives it back in the mode it had,
even when the block raises (describing keyframes in the middle of training must neither update
BatchNorm nor leave the network in eval mode). `batched_descriptors` is the one describe loop of
the networks: parts of `batch_size` items, in eval mode, without gradients, as one C-contiguous
float32 matrix.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

import numpy as np
import torch
from torch import nn


@contextmanager
def eval_mode(net: nn.Module) -> Iterator[nn.Module]:
    """`net` in eval mode inside the block, in its previous mode after it."""
    was_training = net.training
    net.eval()
    try:
        yield net
    finally:
        net.train(was_training)


@torch.no_grad()
def batched_descriptors(
    net: nn.Module, count: int, batch_size: int, dim: int, part: Callable[[slice], torch.Tensor]
) -> np.ndarray:
    """(count, dim) float32: `part(items)` for each slice of `batch_size` items in turn, with
    `net` in eval mode and no gradients; an empty (0, dim) matrix for no items."""
    with eval_mode(net):
        out = [
            part(slice(start, start + batch_size)).float().cpu().numpy()
            for start in range(0, count, batch_size)
        ]
    if not out:
        return np.zeros((0, dim), np.float32)
    return np.ascontiguousarray(np.concatenate(out), dtype=np.float32)
