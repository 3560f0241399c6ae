"""Pooling between pyramid levels: max pooling over a pool neighbourhood, closest (nearest) pooling.

Shadow slots (index = number of support rows) are skipped by default: a row's max is over its real
neighbours only (0 for a row with none). The official code instead reads an appended zero row, so a
row with any shadow slot takes max(…, 0) — and since the matrix width is that of the widest row in
the whole batch, a cloud's features then depend on which clouds share its batch.
`shadow_as_zero=True` reproduces that behaviour.

`max_pool` runs column by column (one (N_q, C) gather and an elementwise maximum per column) and
keeps only the winning row per (query, channel) for backward: the naive gather would materialise
(N_q, P, C) — 120 MB on the level 2→3 pool of a 9,000-point cloud at the paper widths — and its
max over the middle axis is 4–6× slower than this loop on these machines.
"""

from __future__ import annotations

import torch

from cgisnet.kpconv.aggregate import pad_shadow


class MaxPool(torch.autograd.Function):
    """(x (N_s, C), pools (N_q, P), shadow_as_zero) → (N_q, C) channel-wise max per row."""

    @staticmethod
    def forward(ctx, x, pools, shadow_as_zero):  # type: ignore[override]
        x_pad = pad_shadow(x, 0.0 if shadow_as_zero else -torch.inf)
        columns = pools.t().contiguous()  # (P, N_q): one gather of (N_q, C) per column
        out = x_pad.index_select(0, columns[0])
        track = ctx.needs_input_grad[0]
        candidate = torch.empty_like(out)
        if track:
            # Winning column per (query, channel), in the narrowest integer type that fits.
            col_dtype = torch.int16 if pools.shape[1] < 2**15 else torch.int32
            winner_col = torch.zeros(out.shape, dtype=col_dtype, device=out.device)
            better = torch.empty(out.shape, dtype=torch.bool, device=out.device)
        for j in range(1, columns.shape[0]):
            torch.index_select(x_pad, 0, columns[j], out=candidate)
            if track:
                # Strictly greater: the first maximum wins, like torch.max.
                torch.gt(candidate, out, out=better)
                winner_col.masked_fill_(better, j)
            torch.maximum(out, candidate, out=out)
        if not shadow_as_zero:
            out = torch.where(torch.isneginf(out), 0.0, out)  # rows without any real neighbour
        if track:
            ctx.save_for_backward(pools.gather(1, winner_col.long()))
        ctx.num_rows = x.shape[0]
        return out

    @staticmethod
    def backward(ctx, grad_out):  # type: ignore[override]
        (winner,) = ctx.saved_tensors
        channels = grad_out.shape[1]
        grad_pad = grad_out.new_zeros((ctx.num_rows + 1) * channels)
        flat = winner * channels + torch.arange(channels, device=winner.device)
        grad_pad.index_add_(0, flat.reshape(-1), grad_out.reshape(-1))
        return grad_pad.view(ctx.num_rows + 1, channels)[:-1], None, None


def max_pool(x: torch.Tensor, pools: torch.Tensor, shadow_as_zero: bool = False) -> torch.Tensor:
    """Channel-wise max of `x` (N_s, C) over each row of `pools` (N_q, P).

    Shadow slots are skipped (default) or read as zeros (`shadow_as_zero`, the official way).
    """
    if pools.shape[0] == 0:
        return x.new_zeros((0, x.shape[1]))
    return MaxPool.apply(x, pools, bool(shadow_as_zero))


def closest_pool(x: torch.Tensor, upsamples: torch.Tensor) -> torch.Tensor:
    """Feature of the closest support point (column 0) for each query; shadow → zeros."""
    return pad_shadow(x, 0.0).index_select(0, upsamples[:, 0])
