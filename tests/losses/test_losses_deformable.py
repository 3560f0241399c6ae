"""The deformable regulariser (docs/paper.md A.5) against a per-point, per-kernel-point loop."""

from __future__ import annotations

import math

import numpy as np
import torch

from cgisnet.kpconv.operator import KPConv
from cgisnet.kpconv.pyramid import radius_neighbors
from cgisnet.losses import deformable_regularizer, fitting_and_repulsion


def loop_terms(min_d2, kernel, sigma, extent):
    """fitting = mean_{n,k} d²/σ²; repulsive = Σ_i mean_n Σ_{j≠i} min(‖p_i−p_j‖/σ − e, 0)² / K."""
    min_d2, kernel = min_d2.detach().double().numpy(), kernel.detach().double().numpy()
    n, k = min_d2.shape
    fitting = sum(min_d2[a, b] / sigma**2 for a in range(n) for b in range(k)) / (n * k)
    repulsive = 0.0
    for i in range(k):
        per_point = []
        for a in range(n):
            total = 0.0
            for j in range(k):
                if j != i:
                    d = math.dist(kernel[a, i] / sigma, kernel[a, j] / sigma)
                    total += min(d - extent, 0.0) ** 2
            per_point.append(total)
        repulsive += sum(per_point) / n / k
    return fitting, repulsive


def test_terms_match_loop_and_only_push_the_point_itself():
    gen = torch.Generator().manual_seed(0)
    kernel = (torch.randn(6, 15, 3, generator=gen, dtype=torch.float64) * 0.05).requires_grad_()
    min_d2 = torch.rand(6, 15, generator=gen, dtype=torch.float64) * 1e-3
    fit, rep = fitting_and_repulsion(min_d2, kernel, 0.04, 1.2)
    ref_fit, ref_rep = loop_terms(min_d2, kernel, 0.04, 1.2)
    assert rep.item() > 0
    np.testing.assert_allclose([fit.item(), rep.item()], [ref_fit, ref_rep], rtol=1e-10)
    rep.backward()
    # d/dp_i with p_j detached: Σ_{j≠i} 2·min(d−e,0)·(p_i−p_j)/(d·σ) / (N·K), per point.
    k0 = kernel.detach() / 0.04
    expected = torch.zeros_like(kernel)
    for a in range(6):
        for i in range(15):
            for j in range(15):
                if j != i:
                    d = (k0[a, i] - k0[a, j]).norm()
                    expected[a, i] += (
                        2 * min(d - 1.2, 0) * (k0[a, i] - k0[a, j]) / d / 0.04 / 6 / 15
                    )
    torch.testing.assert_close(kernel.grad, expected)


def test_regularizer_sums_every_deformable_module():
    rng = np.random.default_rng(1)
    s = torch.from_numpy(rng.uniform(0, 0.3, (50, 3)).astype(np.float32))
    nb = torch.from_numpy(radius_neighbors(s.numpy(), s.numpy(), 0.15, None))
    torch.manual_seed(1)
    convs = torch.nn.ModuleList(
        [
            KPConv(2, 3, 0.05, 0.02, deformable=True),
            KPConv(2, 3, 0.05, 0.02),
            KPConv(2, 2, 0.05, 0.02, deformable=True),
        ]
    )
    x = torch.randn(50, 2)
    for conv in convs:
        conv(s, s, nb, x)
    total = deformable_regularizer(convs, fitting_power=1.0, repulse_extent=1.2)
    expected = 0.0
    for conv in (convs[0], convs[2]):
        fit, rep = loop_terms(conv.min_d2, conv.deformed_kernel_points, conv.sigma_m, 1.2)
        expected += 2 * fit + rep
    np.testing.assert_allclose(total.item(), expected, rtol=1e-5)
    total.backward()
    assert convs[0].offset_bias.grad.abs().sum() > 0
    with torch.no_grad():
        convs[0](s, s, nb, x)
    assert convs[0].min_d2 is None  # nothing kept without autograd
    convs.requires_grad_(False)  # a frozen encoder (stage 2) keeps nothing either
    for conv in convs:
        conv(s, s, nb, x)
    assert deformable_regularizer(convs).item() == 0.0
