"""NetVLAD over packed point sets (docs/paper.md C.3).

Aggregators follow one contract: `features (ΣN, D), lengths (B,) -> (B, D_out)`, where the rows of
`features` are the points of cloud 0, then cloud 1, … (`lengths[b]` rows each).

VLAD is a sum over points, so a cloud's (D, K) matrix `Σ_i a_i (x_i − c)` splits into per-set
partial sums `S = Σ_i x_i a_iᵀ` and `m = Σ_i a_i` (the residual is `S − c·m`). `NetVLAD.level_sums`
computes them for one packed set, optionally through a `LeakyReLU(Wx + b)` projection, so a caller
with several point sets per cloud (the place head's encoder levels) adds the sums instead of
concatenating the projected points. On the CPU the sums run in row chunks that fit in L2 and the
backward recomputes the chunk's projection instead of keeping the (ΣN, D) projected features: the
head is memory-bound otherwise (benchmarks/bench_place_head.py).
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torch.autograd.function import once_differentiable

CPU_CHUNK_ELEMENTS = 1 << 19
"""Projected values per CPU chunk (2 MiB of float32: one core's L2); 512 rows at D = 1024."""

ASSIGNMENT_FLOOR = 1e-20
"""Soft assignments below this are set to 0. A sharp softmax (a trained or k-means-initialised
head) underflows to subnormal floats, which x86 CPUs process many times slower: a forward +
backward took 3.4x as long without the floor (`benchmarks/bench_assignment_floor.py`, 1 thread).
1e-20 is far below what weights summing to 1 resolve in float32 (eps 1.2e-7): descriptors move
by < 1e-7."""

Projection = tuple[torch.Tensor, torch.Tensor, float]
"""`(weight (D, C), bias (D,), negative_slope)` of `LeakyReLU(x Wᵀ + b)`."""


def check_lengths(rows: int, lengths: torch.Tensor, what: str = "features") -> list[int]:
    """`lengths` as a list, or ValueError when it does not describe `rows` packed rows."""
    if lengths.ndim != 1 or len(lengths) == 0:
        raise ValueError(
            f"lengths must be a non-empty 1-D tensor, got shape {tuple(lengths.shape)}"
        )
    counts = lengths.tolist()
    if rows != sum(counts):
        raise ValueError(f"{what} have {rows} rows but lengths sum to {sum(counts)}")
    if min(counts) < 0:
        raise ValueError(f"{what}: negative lengths {counts}")
    return counts


class _LevelSums(torch.autograd.Function):
    """Per-cloud `S_b = Σ_i p_i a_iᵀ` (B, D, K) and `m_b = Σ_i a_i` (B, K) of one packed set.

    `p = LeakyReLU(x Wᵀ + b)` (or `x` without a projection), `a = softmax(p Waᵀ + ba)`. Only the
    (N, K) assignments are saved beside the inputs; the backward recomputes `p` chunk by chunk.
    """

    @staticmethod
    def forward(ctx, x, proj_w, proj_b, assign_w, assign_b, counts, slope, chunk_rows):
        num_k, dim = assign_w.shape
        sums = x.new_zeros(len(counts), dim, num_k)
        mass = x.new_zeros(len(counts), num_k)
        assign = x.new_empty(x.shape[0], num_k)
        for b, start, stop in _chunks(counts, chunk_rows):
            p = _project(x[start:stop], proj_w, proj_b, slope, keep_pre=False)[1]
            a = torch.softmax(torch.addmm(assign_b, p, assign_w.T), dim=1)
            a.masked_fill_(a < ASSIGNMENT_FLOOR, 0.0)
            assign[start:stop] = a
            sums[b].addmm_(p.T, a)
            mass[b] += a.sum(dim=0)
        ctx.save_for_backward(x, proj_w, proj_b, assign_w, assign)
        ctx.counts, ctx.slope, ctx.chunk_rows = counts, slope, chunk_rows
        return sums, mass

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_sums, grad_mass):
        x, proj_w, proj_b, assign_w, assign = ctx.saved_tensors
        need_x, need_pw, need_pb, need_aw, need_ab = ctx.needs_input_grad[:5]
        projected = proj_w is not None
        gx = torch.empty_like(x, memory_format=torch.contiguous_format) if need_x else None
        gpw = torch.zeros_like(proj_w) if projected and need_pw else None
        gpb = torch.zeros_like(proj_b) if projected and need_pb else None
        gaw = torch.zeros_like(assign_w) if need_aw else None
        gab = assign_w.new_zeros(assign_w.shape[0]) if need_ab else None
        for b, start, stop in _chunks(ctx.counts, ctx.chunk_rows):
            xc, a = x[start:stop], assign[start:stop]
            pre, p = _project(xc, proj_w, proj_b, ctx.slope, keep_pre=True)
            g_s = grad_sums[b]
            da = torch.addmm(grad_mass[b], p, g_s)  # ∂L/∂a through S and m
            dl = a * (da - (da * a).sum(dim=1, keepdim=True))  # softmax backward
            if gaw is not None:
                gaw.addmm_(dl.T, p)
            if gab is not None:
                gab += dl.sum(dim=0)
            if not (need_x or gpw is not None or gpb is not None):
                continue
            dp = torch.addmm(a @ g_s.T, dl, assign_w)  # ∂L/∂p through S and the logits
            if projected:
                # LeakyReLU's own backward kernel (torch.where is ~20x slower here).
                dp = torch.ops.aten.leaky_relu_backward(dp, pre, ctx.slope, False)
                if gpw is not None:
                    gpw.addmm_(dp.T, xc)
                if gpb is not None:
                    gpb += dp.sum(dim=0)
                if gx is not None:
                    torch.mm(dp, proj_w, out=gx[start:stop])
            elif gx is not None:
                gx[start:stop] = dp
        return gx, gpw, gpb, gaw, gab, None, None, None


def _project(x, weight, bias, slope, keep_pre):
    """(pre-activation, activation) of one chunk; the identity without a projection.

    Without `keep_pre` the activation overwrites the pre-activation (returned as the same tensor).
    """
    if weight is None:
        return x, x
    pre = torch.addmm(bias, x, weight.T)
    if keep_pre:
        return pre, F.leaky_relu(pre, slope)
    return pre, F.leaky_relu_(pre, slope)


def _chunks(counts: list[int], chunk_rows: int):
    """(cloud, start, stop) row ranges: each cloud's rows in pieces of at most `chunk_rows`."""
    start = 0
    for b, n in enumerate(counts):
        for lo in range(start, start + n, chunk_rows):
            yield b, lo, min(lo + chunk_rows, start + n)
        start += n


class NetVLAD(nn.Module):
    """Soft-assignment VLAD with intra- and global L2, a linear reduction and a final L2.

    As CGiS-Net: assignment `Linear(D, K)` with bias and no BatchNorm, centres `N(0, 1)/√D`, residuals
    `Σ a_ik (x_i − c_k)`, L2 over D per cluster, flatten row-major (index d·K + k), L2,
    `Linear(D·K, out_dim)` with bias, L2. No gating.
    """

    def __init__(self, feature_dim: int = 1024, num_clusters: int = 64, out_dim: int = 256) -> None:
        super().__init__()
        self.feature_dim = feature_dim
        self.num_clusters = num_clusters
        self.out_dim = out_dim
        self.assignment = nn.Linear(feature_dim, num_clusters, bias=True)
        self.centres = nn.Parameter(torch.randn(feature_dim, num_clusters) / feature_dim**0.5)
        self.reduction = nn.Linear(feature_dim * num_clusters, out_dim, bias=True)

    @torch.no_grad()
    def init_from_features(
        self, features: torch.Tensor, seed: int = 0, tail: float = 0.01, iterations: int = 25
    ) -> float:
        """Arandjelović et al.'s NetVLAD initialisation from sample features (N, D): centres =
        k-means centroids, assignment `w_k = 2α c_k`, `b_k = −α‖c_k‖²` — the softmax of
        `−α‖x − c_k‖²` — with α such that a point's second-nearest centre gets `tail` of the
        weight of its nearest on average. Returns α.

        Why (measured, #15): with PyTorch's default init the assignment is nearly uniform (entropy
        4.14 of ln 64 = 4.16 nats on demo features) and every cluster's residual is dominated by
        the cloud's mean feature, so the untrained descriptor is a function of mean pooling and
        the head needs many steps before its clusters mean anything.
        """
        import faiss  # the project's vector library; here only for its k-means

        x = features.detach().float().cpu().contiguous().numpy()
        k = self.num_clusters
        if x.shape[0] < k or x.shape[1] != self.feature_dim:
            raise ValueError(
                f"NetVLAD init needs at least {k} features of size {self.feature_dim}, "
                f"got {tuple(x.shape)}"
            )
        kmeans = faiss.Kmeans(x.shape[1], k, niter=iterations, seed=seed, verbose=False)
        kmeans.train(x)
        centres = kmeans.centroids
        index = faiss.IndexFlatL2(x.shape[1])
        index.add(centres)
        sq, _ = index.search(x, 2)
        gap = float(np.mean(sq[:, 1] - sq[:, 0]))
        alpha = -np.log(tail) / max(gap, 1e-12)
        c = torch.from_numpy(centres).to(self.centres)
        self.centres.copy_(c.T)
        self.assignment.weight.copy_(2 * alpha * c)
        self.assignment.bias.copy_(-alpha * (c**2).sum(dim=1))
        return float(alpha)

    def level_sums(
        self, features: torch.Tensor, counts: list[int], projection: Projection | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-cloud `Σ p_i a_iᵀ` (B, D, K) and `Σ a_i` (B, K) of packed `features` (ΣN, C).

        `p = LeakyReLU(x Wᵀ + b)` with `projection = (W, b, slope)`, else `p = x` (C = D).
        `counts` (already checked against the rows) may hold zeros.
        """
        proj_w, proj_b, slope = projection if projection is not None else (None, None, 0.0)
        if features.device.type == "cpu":
            chunk_rows = max(1, CPU_CHUNK_ELEMENTS // self.feature_dim)
        else:  # launches cost more than memory traffic there: one chunk per cloud
            chunk_rows = max([1, *counts])
        return _LevelSums.apply(
            features,
            proj_w,
            proj_b,
            self.assignment.weight,
            self.assignment.bias,
            counts,
            float(slope),
            chunk_rows,
        )

    def vlad_from_sums(self, sums: torch.Tensor, mass: torch.Tensor) -> torch.Tensor:
        """The normalised (B, D·K) VLAD vectors from summed `level_sums` outputs."""
        v = sums - self.centres * mass[:, None, :]  # (B, D, K) residual sums
        v = F.normalize(v, p=2, dim=1)
        return F.normalize(v.reshape(v.shape[0], -1), p=2, dim=1)

    def descriptor_from_sums(self, sums: torch.Tensor, mass: torch.Tensor) -> torch.Tensor:
        """Unit (B, out_dim) descriptors from summed `level_sums` outputs."""
        return F.normalize(self.reduction(self.vlad_from_sums(sums, mass)), p=2, dim=1)

    def vlad(self, features: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        """The normalised (B, D·K) VLAD vectors before the reduction."""
        counts = check_lengths(features.shape[0], lengths)
        if min(counts) <= 0:
            raise ValueError(f"every cloud needs at least one point, got lengths {counts}")
        return self.vlad_from_sums(*self.level_sums(features, counts))

    def forward(self, features: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        return F.normalize(self.reduction(self.vlad(features, lengths)), p=2, dim=1)
