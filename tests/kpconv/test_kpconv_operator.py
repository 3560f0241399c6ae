"""The KPConv operator against per-point / per-neighbour / per-kernel-point loops."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import cgisnet.kpconv.aggregate as aggregate
from cgisnet.kpconv.aggregate import kpconv_aggregate
from cgisnet.kpconv.operator import KPConv
from cgisnet.kpconv.pyramid import radius_neighbors


def loop_kpconv(q, s, nb, x, kernel, weights, sigma):
    """out(q) = Σ_k W_kᵀ Σ_j max(0, 1 − ‖(x_j − q) − p_k‖/σ) f_j, shadow neighbours skipped."""
    q, s, x, kernel, weights = (t.detach().double().numpy() for t in (q, s, x, kernel, weights))
    n_q, width = nb.shape
    k_pts, _, c_out = weights.shape
    out = np.zeros((n_q, c_out))
    for i in range(n_q):
        for j in range(width):
            idx = int(nb[i, j])
            if idx == len(s):
                continue
            y = s[idx] - q[i]
            for k in range(k_pts):
                p = kernel[i, k] if kernel.ndim == 3 else kernel[k]
                h = max(0.0, 1.0 - float(np.linalg.norm(y - p)) / sigma)
                out[i] += h * (x[idx] @ weights[k])
    return torch.from_numpy(out)


def loop_min_d2(q, s, nb, kernel):
    """min over a row's neighbours (shadow = the point at 1e6) of ‖(x_j − q) − p̃_k‖²."""
    q, s, kernel = (t.detach().double().numpy() for t in (q, s, kernel))
    n_q, k_pts = kernel.shape[:2]
    out = np.zeros((n_q, k_pts))
    for i in range(n_q):
        for k in range(k_pts):
            best = float("inf")
            for idx in nb[i].tolist():
                pt = np.full(3, 1e6) if idx == len(s) else s[idx]
                best = min(best, float(((pt - q[i] - kernel[i, k]) ** 2).sum()))
            out[i, k] = best
    return torch.from_numpy(out)


def small_problem(n_support=40, n_query=20, radius=0.12, seed=0):
    rng = np.random.default_rng(seed)
    s = rng.uniform(0, 0.3, (n_support, 3)).astype(np.float32)
    s[:, 2] *= 0.3
    q = s[:n_query] + rng.normal(0, 0.01, (n_query, 3)).astype(np.float32)
    nb = radius_neighbors(q, s, radius, None)
    return torch.from_numpy(q), torch.from_numpy(s), torch.from_numpy(nb)


def test_rigid_kpconv_matches_loops():
    q, s, nb = small_problem()
    torch.manual_seed(0)
    conv = KPConv(5, 4, radius_m=0.05, sigma_m=0.02)
    x = torch.randn(len(s), 5)
    got = conv(q, s, nb, x)
    ref = loop_kpconv(q, s, nb, x, conv.kernel_points, conv.weights, 0.02)
    assert ref.abs().max() > 0.1  # neighbourhoods are populated
    torch.testing.assert_close(got.detach().double(), ref, rtol=1e-4, atol=1e-5)


def test_deformable_kpconv_matches_loops_and_keeps_min_d2():
    q, s, nb = small_problem(seed=1)
    torch.manual_seed(1)
    conv = KPConv(3, 6, radius_m=0.05, sigma_m=0.02, deformable=True)
    with torch.no_grad():
        conv.offset_bias.uniform_(-0.5, 0.5)  # real deformation
    x = torch.randn(len(s), 3)
    got = conv(q, s, nb, x)
    off = conv.offset_conv
    raw = loop_kpconv(q, s, nb, x, off.kernel_points, off.weights, 0.02)
    deformed = (
        conv.kernel_points.double() + (raw + conv.offset_bias.double()).view(-1, 15, 3) * 0.02
    )
    ref = loop_kpconv(q, s, nb, x, deformed, conv.weights, 0.02)
    torch.testing.assert_close(got.detach().double(), ref, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(
        conv.deformed_kernel_points.detach().double(), deformed, rtol=1e-4, atol=1e-6
    )
    torch.testing.assert_close(
        conv.min_d2.detach().double(), loop_min_d2(q, s, nb, deformed), rtol=1e-4, atol=1e-7
    )


def test_shadow_neighbours_contribute_nothing():
    q, s, nb = small_problem(seed=2)
    torch.manual_seed(2)
    conv = KPConv(2, 3, radius_m=0.05, sigma_m=0.02)
    x = torch.randn(len(s), 2)
    padded = torch.cat([nb, torch.full((len(nb), 9), len(s))], dim=1)
    torch.testing.assert_close(conv(q, s, padded, x), conv(q, s, nb, x))


def test_chunking_and_pruning_change_nothing(monkeypatch):
    q, s, nb = small_problem(n_support=60, n_query=40, radius=0.3, seed=3)  # wide rows: pruning
    torch.manual_seed(3)
    conv = KPConv(4, 5, radius_m=0.05, sigma_m=0.02, deformable=True)
    x = torch.randn(len(s), 4, requires_grad=True)

    def run():
        out = conv(q, s, nb, x)
        (out**2).sum().backward()
        grads = [x.grad.clone()] + [p.grad.clone() for p in conv.parameters()]
        x.grad = None
        conv.zero_grad()
        return out.detach(), grads

    monkeypatch.setattr(aggregate, "PRUNE_WIDTH_RATIO", 0.0)  # never prune, one chunk
    out_ref, grads_ref = run()
    monkeypatch.setattr(aggregate, "PRUNE_WIDTH_RATIO", 0.8)
    monkeypatch.setattr(aggregate, "CHUNK_ELEMENTS", 64)  # 16-row chunks
    out, grads = run()
    torch.testing.assert_close(out, out_ref, rtol=1e-5, atol=1e-6)
    for a, b in zip(grads, grads_ref, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("per_query_kernel", [False, True])
def test_aggregate_gradients_pass_gradcheck(per_query_kernel, monkeypatch):
    monkeypatch.setattr(aggregate, "CHUNK_ELEMENTS", 100)
    q, s, nb = small_problem(n_support=25, n_query=18, radius=0.2, seed=4)
    q, s = q.double(), s.double()
    gen = torch.Generator().manual_seed(4)
    x = torch.randn(len(s), 3, dtype=torch.float64, generator=gen, requires_grad=True)
    w = torch.randn(15, 3, 2, dtype=torch.float64, generator=gen, requires_grad=True)
    shape = (len(q), 15, 3) if per_query_kernel else (15, 3)
    kernel = (torch.randn(shape, dtype=torch.float64, generator=gen) * 0.04).requires_grad_(
        per_query_kernel
    )
    inputs = (x, w, kernel) if per_query_kernel else (x, w)

    def fn(*args):
        kern = args[2] if per_query_kernel else kernel
        return kpconv_aggregate(q, s, nb, args[0], kern, args[1], 0.05)[0]

    assert torch.autograd.gradcheck(fn, inputs, fast_mode=True)


def test_weights_init_and_kernel_buffer():
    conv = KPConv(64, 32, radius_m=0.1, sigma_m=0.04, deformable=True)
    bound = 1.0 / np.sqrt(64 * 32)  # kaiming_uniform(a=√5) with fan_in = C_in·C_out
    assert conv.weights.shape == (15, 64, 32)
    assert conv.weights.abs().max() <= bound
    assert conv.weights.abs().max() > 0.9 * bound
    assert "kernel_points" in dict(conv.named_buffers())
    assert "kernel_points" not in dict(conv.named_parameters())
    assert torch.equal(conv.offset_bias, torch.zeros(45))
    assert conv.offset_conv.weights.shape == (15, 64, 45)
    assert conv.kernel_points.norm(dim=1).max() < 0.1  # scaled by r


@pytest.mark.parametrize("bias", [0.0, 2.0])
def test_min_d2_is_exact_past_the_reach_cut(bias):
    # Dense support, wide rows: nearest neighbours before the cut (kept), or searched past it.
    rng = np.random.default_rng(5)
    s = rng.uniform(0, 0.3, (1500, 3)).astype(np.float32)
    q = rng.uniform(0.1, 0.2, (20, 3)).astype(np.float32)
    nb = torch.from_numpy(radius_neighbors(q, s, 0.12, None))
    q, s = torch.from_numpy(q), torch.from_numpy(s)
    torch.manual_seed(5)
    conv = KPConv(2, 3, radius_m=0.075, sigma_m=0.03, deformable=True)
    with torch.no_grad():
        conv.offset_bias.uniform_(-bias, bias)  # with 2: some kernel points leave the cloud
    conv(q, s, nb, torch.randn(1500, 2))
    assert conv.min_d2 is not None
    ref = loop_min_d2(q, s, nb, conv.deformed_kernel_points)
    torch.testing.assert_close(conv.min_d2.detach().double(), ref, rtol=1e-4, atol=1e-8)
    rows_all_within = (ref < 0.03**2).all(dim=1).sum()
    assert rows_all_within > 0 if bias == 0.0 else rows_all_within < 20
