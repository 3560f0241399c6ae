"""The KPConv core as one chunked autograd function (forward and hand-written backward).

    out(q) = Σ_k W_kᵀ Σ_j h_jk f_j,   h_jk = max(0, 1 − ‖(x_j − q) − p̃_k‖ / σ)

Why a custom function: autograd on the plain formula materialises (N, H, C_in) gathered features
and (N, K, H) influences for the whole level — hundreds of MB on a wide level — and on these
machines first-touching fresh memory costs more than the arithmetic. Here queries are processed in
chunks whose temporaries stay a few MB (re-used by the allocator); backward keeps only the pruned
neighbour indices, the influences and the (N, K·C_in) kernel-weighted features, and re-gathers the
neighbour features when it needs them.

For the whole level: neighbour offsets, then the columns past the kernel's reach are cut. Per
chunk: exact distances (cdist without the matmul trick) → pruning of neighbours farther than σ from
every kernel point (their h is 0 for all k, so dropping them is exact: docs/paper.md A.5's top-k pruning,
applied per chunk and to rigid convolutions too) → influences → `index_select` gather → `bmm` →
one matmul with W reshaped (K·C_in, C_out). Backward gives the gradients of the features, of the
weights and — for deformable convolutions — of the per-query kernel points (through h); point
positions are not differentiated.

Also returned (no gradient): for every (query, kernel point) the column of the nearest neighbour
over the full, uncut row, which the deformable fitting regulariser needs.
"""

from __future__ import annotations

import torch

SHADOW_COORD = 1e6
CHUNK_ELEMENTS = 1 << 20
"""Target size (floats) of the largest per-chunk temporary; keeps chunks cache- and malloc-friendly."""
PRUNE_WIDTH_RATIO = 0.8
"""Compact a chunk's neighbours when its widest in-range row is below this fraction of the width."""


def gather_rows(values: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """values[index] for an index of any shape via `index_select`: (*index.shape, C)."""
    return values.index_select(0, index.reshape(-1)).view(*index.shape, values.shape[1])


def pad_shadow(values: torch.Tensor, fill: float) -> torch.Tensor:
    """`values` (N, C) with one extra row of `fill`, the row the shadow index points to."""
    return torch.cat((values, values.new_full((1, values.shape[1]), fill)), dim=0)


def chunk_rows(num_queries: int, width: int, num_kernel: int, channels: int) -> int:
    """Queries per chunk so that the largest temporary holds about `CHUNK_ELEMENTS` floats."""
    biggest = max(width * channels, width * num_kernel, num_kernel * channels, 1)
    return max(16, min(num_queries, CHUNK_ELEMENTS // biggest))


def kernel_distances(kernel: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
    """Exact distances (c, K, H) from kernel points (K, 3) or (c, K, 3) to offsets (c, H, 3)."""
    if kernel.dim() == 2:
        kernel = kernel.unsqueeze(0).expand(offsets.shape[0], -1, -1)
    return torch.cdist(kernel, offsets, compute_mode="donot_use_mm_for_euclid_dist")


def kernel_reach(kernel: torch.Tensor, sigma: float) -> torch.Tensor:
    """max_k ‖p̃_k‖ + σ (slightly inflated against rounding): scalar, or (N, 1) per query."""
    reach = (kernel.norm(dim=-1).amax(dim=-1) + sigma) * (1.0 + 1e-5)
    return reach.reshape(-1, 1) if reach.dim() else reach


def reach_prefix(
    neighb: torch.Tensor, offsets: torch.Tensor, kernel: torch.Tensor, sigma: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Cut the columns after the last neighbour within reach of the kernel (exact).

    A neighbour at ‖y‖ ≥ max_k ‖p̃_k‖ + σ is ≥ σ from every kernel point, so its h is 0. Rows from
    the collate are sorted by distance, so the in-reach neighbours form a prefix and this removes
    most columns of the wide (6·dl) deformable neighbourhoods before any kernel distance.
    """
    reach = kernel_reach(kernel, sigma)
    in_reach = (offsets * offsets).sum(dim=-1) < reach * reach  # (N, H)
    width = neighb.shape[1]
    cols = torch.arange(1, width + 1, device=neighb.device)
    last = int((in_reach * cols).amax()) if in_reach.numel() else 0
    if last >= width:
        return neighb, offsets
    last = max(last, 1)
    return neighb[:, :last], offsets[:, :last]


def prune_chunk(
    neighb: torch.Tensor, dist: torch.Tensor, sigma: float, shadow: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Drop neighbours out of range of every kernel point (exact for linear influence)."""
    in_range = dist.amin(dim=1) < sigma  # (c, H)
    kept = int(in_range.sum(dim=1).max())
    if kept >= PRUNE_WIDTH_RATIO * neighb.shape[1]:
        return neighb, dist
    kept = max(kept, 1)
    valid, cols = torch.sort(in_range.to(torch.uint8), dim=1, descending=True, stable=True)
    cols, valid = cols[:, :kept], valid[:, :kept].bool()
    neighb = torch.where(valid, neighb.gather(1, cols), shadow)
    dist = dist.gather(2, cols.unsqueeze(1).expand(-1, dist.shape[1], -1))
    return neighb, dist


def nearest_columns(kernel: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
    """Column of the nearest neighbour (N, K) of every kernel point over the full, uncut rows.

    Only the arg-min is needed (the regulariser recomputes the exact squared distance of the
    chosen neighbour with autograd), so the cheap expansion ‖y‖² − 2·p·y + ‖p‖² is used; rounding
    can only swap neighbours whose distances agree to ~1e-7·‖y‖².
    """
    if kernel.dim() == 2:
        kernel = kernel.unsqueeze(0).expand(offsets.shape[0], -1, -1)
    sq = torch.baddbmm(
        (offsets * offsets).sum(dim=-1).unsqueeze(1), kernel, offsets.transpose(1, 2), alpha=-2.0
    )  # (c, K, H), up to the per-(q, k) constant ‖p‖² which does not move the arg-min
    return sq.argmin(dim=2)


class KPConvAggregate(torch.autograd.Function):
    """(q, s, neighb, x, kernel, weights, σ, want_nearest) → (out (N, C_out), nearest (N, K))."""

    @staticmethod
    def forward(ctx, q_pts, s_pts, neighb, x, kernel, weights, sigma, want_nearest):  # type: ignore[override]
        n = neighb.shape[0]
        k, c_in, c_out = weights.shape
        per_query_kernel = kernel.dim() == 3
        s_pad = pad_shadow(s_pts, SHADOW_COORD)
        x_pad = pad_shadow(x, 0.0)
        w_flat = weights.reshape(k * c_in, c_out)
        out = x.new_empty((n, c_out))
        nearest = torch.zeros(
            (n, k) if want_nearest else (0, k), dtype=torch.int64, device=x.device
        )
        keep_weighted = ctx.needs_input_grad[5]
        full_offsets = gather_rows(s_pad, neighb) - q_pts.unsqueeze(1)  # (N, H, 3), small
        neighb, all_offsets = reach_prefix(neighb, full_offsets, kernel, sigma)
        step = chunk_rows(n, neighb.shape[1], k, max(c_in, c_out))
        kept_neighb, kept_influence, kept_weighted = [], [], []
        for start in range(0, n, step):
            stop = min(n, start + step)
            nb, offsets = neighb[start:stop], all_offsets[start:stop]
            kern = kernel[start:stop] if per_query_kernel else kernel
            dist = kernel_distances(kern, offsets)
            if want_nearest:
                nearest[start:stop] = nearest_columns(kern, full_offsets[start:stop])
            nb, dist = prune_chunk(nb, dist, sigma, s_pts.shape[0])
            influence = dist.mul_(-1.0 / sigma).add_(1.0).clamp_(min=0.0)  # (c, K, H')
            weighted = torch.bmm(influence, gather_rows(x_pad, nb))  # (c, K, C_in)
            torch.mm(weighted.view(stop - start, k * c_in), w_flat, out=out[start:stop])
            kept_neighb.append(nb)
            kept_influence.append(influence)
            # Cheaper to keep (c, K·C_in) than to re-gather (c, H', C_in) for the weight gradient.
            kept_weighted.append(weighted if keep_weighted else None)
        ctx.save_for_backward(q_pts, s_pts, x, kernel, weights)
        ctx.kept = (kept_neighb, kept_influence, kept_weighted, step, sigma)
        ctx.mark_non_differentiable(nearest)
        return out, nearest

    @staticmethod
    def backward(ctx, grad_out, _grad_nearest):  # type: ignore[override]
        q_pts, s_pts, x, kernel, weights = ctx.saved_tensors
        kept_neighb, kept_influence, kept_weighted, step, sigma = ctx.kept
        k, c_in, c_out = weights.shape
        need_x, need_kernel, need_w = ctx.needs_input_grad[3:6]
        per_query_kernel = kernel.dim() == 3
        x_pad = pad_shadow(x, 0.0)
        s_pad = pad_shadow(s_pts, SHADOW_COORD) if need_kernel else None
        w_flat = weights.reshape(k * c_in, c_out)
        grad_x = torch.zeros_like(x_pad) if need_x else None
        grad_w = torch.zeros_like(w_flat) if need_w else None
        grad_kernel = torch.zeros_like(kernel) if need_kernel else None
        grad_out = grad_out.contiguous()
        for i, start in enumerate(range(0, grad_out.shape[0], step)):
            stop = min(grad_out.shape[0], start + step)
            nb, influence = kept_neighb[i], kept_influence[i]
            g = grad_out[start:stop]
            if need_w:
                grad_w.addmm_(kept_weighted[i].view(stop - start, k * c_in).t(), g)
            g_weighted = (g @ w_flat.t()).view(stop - start, k, c_in)
            if need_x:
                g_feats = torch.bmm(influence.transpose(1, 2), g_weighted)  # (c, H', C_in)
                grad_x.index_add_(0, nb.reshape(-1), g_feats.reshape(-1, c_in))
            if need_kernel:
                # h = 1 − d/σ inside the range: ∂h/∂p = (y − p) / (σ d); zero outside.
                feats = gather_rows(x_pad, nb)  # (c, H', C_in)
                g_infl = torch.bmm(g_weighted, feats.transpose(1, 2))  # (c, K, H')
                offsets = gather_rows(s_pad, nb) - q_pts[start:stop].unsqueeze(1)
                kern = kernel[start:stop] if per_query_kernel else kernel.unsqueeze(0)
                diff = offsets.unsqueeze(1) - kern.unsqueeze(2)  # y − p, (c, K, H', 3)
                dist = diff.norm(dim=-1, keepdim=True)
                coef = torch.where(influence > 0, g_infl, 0.0).unsqueeze(-1) / sigma
                pulled = (coef * diff / dist.clamp_min(1e-12)).sum(dim=2)  # (c, K, 3)
                if per_query_kernel:
                    grad_kernel[start:stop] = pulled
                else:
                    grad_kernel += pulled.sum(dim=0)
        if grad_x is not None:
            grad_x = grad_x[:-1]
        if grad_w is not None:
            grad_w = grad_w.view(k, c_in, c_out)
        return None, None, None, grad_x, grad_kernel, grad_w, None, None


def kpconv_aggregate(
    q_pts: torch.Tensor,
    s_pts: torch.Tensor,
    neighb: torch.Tensor,
    x: torch.Tensor,
    kernel: torch.Tensor,
    weights: torch.Tensor,
    sigma: float,
    want_nearest: bool = False,
) -> tuple[torch.Tensor, torch.Tensor]:
    """KPConv output (N, C_out) and nearest-neighbour columns (N, K); see the module docstring.

    `kernel` is (K, 3) for a rigid convolution or (N, K, 3) (deformed, per query). The nearest
    columns are only computed with `want_nearest` (else an empty (0, K) tensor is returned).
    """
    return KPConvAggregate.apply(
        q_pts, s_pts, neighb, x, kernel, weights, float(sigma), bool(want_nearest)
    )
