"""The deformable-KPConv offset regulariser (docs/paper.md A.5, `p2p_fitting_regularizer`).

For every deformable KPConv of the last forward pass, with σ its influence distance:

- fitting = mean over (queries, kernel points) of min_j ‖p̃_k − y_j‖² / σ²  (pulls each deformed
  kernel point towards the closest input point);
- repulsive = Σ_i mean over queries of Σ_{j≠i} min(‖p̃_i − p̃_j‖/σ − repulse_extent, 0)², / K,
  where the other kernel points p̃_j are detached (only p̃_i is pushed).

Total = `fitting_power` × (2 · Σ fitting + Σ repulsive), summed over the modules.
"""

from __future__ import annotations

import torch
from torch import nn

from cgisnet.kpconv.operator import KPConv


def deformable_convs(model: nn.Module) -> list[KPConv]:
    """The deformable KPConv modules of `model`, in module order."""
    return [m for m in model.modules() if isinstance(m, KPConv) and m.deformable]


def fitting_and_repulsion(
    min_d2: torch.Tensor, kernel: torch.Tensor, sigma_m: float, repulse_extent: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """(fitting, repulsive) terms of one module from its min squared distances (N, K) and
    deformed kernel points (N, K, 3)."""
    fitting = (min_d2 / sigma_m**2).mean()
    locs = kernel / sigma_m
    k = locs.shape[1]
    # Pairwise distances p̃_i → detached p̃_j; the diagonal is excluded below.
    diff = locs.unsqueeze(2) - locs.detach().unsqueeze(1)  # (N, K_i, K_j, 3)
    eye = torch.eye(k, dtype=locs.dtype, device=locs.device)
    # +1 on the diagonal keeps sqrt away from 0 there (its gradient would be NaN); masked anyway.
    dist = torch.sqrt((diff**2).sum(dim=-1) + eye)
    penalty = torch.clamp(dist - repulse_extent, max=0.0) ** 2
    off_diagonal = 1.0 - eye
    per_point = (penalty * off_diagonal).sum(dim=2)  # (N, K_i): Σ_{j≠i}
    repulsive = per_point.mean(dim=0).sum() / k
    return fitting, repulsive


def deformable_regularizer(
    model: nn.Module, fitting_power: float = 1.0, repulse_extent: float = 1.2
) -> torch.Tensor:
    """The regulariser of docs/paper.md A.5 over every deformable KPConv of the last forward (with grad).

    Zero (a tensor) when the model has no deformable convolution or ran without autograd.
    """
    fitting, repulsive = None, None
    for conv in deformable_convs(model):
        if conv.min_d2 is None or conv.deformed_kernel_points is None:
            continue
        f, r = fitting_and_repulsion(
            conv.min_d2, conv.deformed_kernel_points, conv.sigma_m, repulse_extent
        )
        fitting = f if fitting is None else fitting + f
        repulsive = r if repulsive is None else repulsive + r
    if fitting is None:
        return torch.zeros(())
    return fitting_power * (2.0 * fitting + repulsive)
