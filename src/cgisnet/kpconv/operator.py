"""The KPConv operator (docs/paper.md A.4) and its deformable variant (docs/paper.md A.5) as `nn.Module`s.

For a query q with pre-computed neighbours x_j (global indices, shadow index = number of support
points → an appended dummy point at 1e6 with a zero feature row):

    y_j = x_j − q,   d_jk = ‖y_j − p̃_k‖,   h_jk = max(0, 1 − d_jk / σ)   ('linear' influence),
    out(q) = Σ_k W_kᵀ Σ_j h_jk f_j                                           ('sum' aggregation).

The arithmetic lives in `cgisnet.kpconv.aggregate` (chunked, exact neighbour pruning).

Deformable: a rigid offset KPConv (same K, neighbours, r and σ) maps the input features to 3K
channels, plus a zero-initialised `offset_bias`; offsets = that output × σ, deformed kernel point
p̃_k(q) = p_k + Δ_k(q). Neighbours farther than σ from every deformed kernel point are pruned — for
the linear influence this is the same as keeping them with h = 0, so outputs and gradients equal
the official top-k pruning. The minimum squared distance of each deformed kernel point to all its
(unpruned) neighbours and the deformed points are kept on the module, with their gradients, for the
regulariser (`cgisnet.losses.deformable`) — only when the offsets can receive gradients.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from cgisnet.kpconv.aggregate import SHADOW_COORD, kpconv_aggregate, pad_shadow
from cgisnet.kpconv.kernel_points import oriented_kernel_points


class KPConv(nn.Module):
    """Kernel point convolution, linear influence, sum aggregation; rigid or deformable."""

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        radius_m: float,
        sigma_m: float,
        num_kernel_points: int = 15,
        deformable: bool = False,
        generator: torch.Generator | None = None,
    ) -> None:
        """`radius_m` scales the kernel points (the rigid conv radius r, even when deformable);
        `sigma_m` is the influence distance σ. `generator` seeds the kernel orientation/noise."""
        super().__init__()
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.radius_m = float(radius_m)
        self.sigma_m = float(sigma_m)
        self.num_kernel_points = num_kernel_points
        self.deformable = deformable
        self.weights = nn.Parameter(torch.empty(num_kernel_points, in_channels, out_channels))
        # PyTorch's fan-in for a (K, C_in, C_out) tensor is C_in·C_out — as the official init.
        nn.init.kaiming_uniform_(self.weights, a=math.sqrt(5), generator=generator)
        kp = oriented_kernel_points(num_kernel_points, radius_m, generator)
        self.register_buffer("kernel_points", kp)
        if deformable:
            self.offset_conv = KPConv(
                in_channels,
                3 * num_kernel_points,
                radius_m,
                sigma_m,
                num_kernel_points,
                deformable=False,
                generator=generator,
            )
            self.offset_bias = nn.Parameter(torch.zeros(3 * num_kernel_points))
        else:
            self.offset_conv = None
            self.register_parameter("offset_bias", None)
        # Kept for the deformable regulariser (only while autograd records).
        self.min_d2: torch.Tensor | None = None
        self.deformed_kernel_points: torch.Tensor | None = None

    def extra_repr(self) -> str:
        return (
            f"{self.in_channels}→{self.out_channels}, K={self.num_kernel_points}, "
            f"r={self.radius_m:.3f} m, σ={self.sigma_m:.3f} m, deformable={self.deformable}"
        )

    def forward(
        self, q_pts: torch.Tensor, s_pts: torch.Tensor, neighb: torch.Tensor, x: torch.Tensor
    ) -> torch.Tensor:
        """Features (N_q, C_out) at `q_pts` (N_q, 3) from `x` (N_s, C_in) at `s_pts` (N_s, 3);
        `neighb` (N_q, H) int64 indices into `s_pts`, shadow = N_s."""
        if self.deformable:
            unscaled = self.offset_conv(q_pts, s_pts, neighb, x) + self.offset_bias
            shifts = unscaled.view(-1, self.num_kernel_points, 3) * self.sigma_m
            kernel = self.kernel_points.unsqueeze(0) + shifts
        else:
            kernel = self.kernel_points
        # Only when the offsets can learn (not under no_grad, not in a frozen encoder).
        keep = self.deformable and torch.is_grad_enabled() and kernel.requires_grad
        out, nearest = kpconv_aggregate(
            q_pts, s_pts, neighb, x, kernel, self.weights, self.sigma_m, want_nearest=keep
        )
        if keep:
            self._keep_for_regularizer(q_pts, s_pts, neighb, kernel, nearest)
        else:
            self.min_d2, self.deformed_kernel_points = None, None
        return out

    def _keep_for_regularizer(
        self,
        q_pts: torch.Tensor,
        s_pts: torch.Tensor,
        neighb: torch.Tensor,
        kernel: torch.Tensor,
        nearest: torch.Tensor,
    ) -> None:
        """Store min_j d²(p̃_k, x_j) (N, K), differentiable in p̃, and p̃ (N, K, 3)."""
        closest = neighb.gather(1, nearest)  # (N, K) support rows
        pts = pad_shadow(s_pts, SHADOW_COORD).index_select(0, closest.reshape(-1))
        pts = pts.view(*closest.shape, 3) - q_pts.unsqueeze(1)
        self.min_d2 = ((pts - kernel) ** 2).sum(dim=-1)
        self.deformed_kernel_points = kernel
