"""spconv on the CPU with `ensure_spconv_cpu_backward`: outputs and gradients of the sparse
convolutions MinkLoc3D uses, against dense `F.conv3d` / `F.conv_transpose3d` (float64)."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

pytest.importorskip("spconv")

from cgisnet.methods.minkloc3d.spconv_cpu import ensure_spconv_cpu_backward, import_spconv

SHAPE = (6, 6, 6)
BATCH, CIN, COUT = 2, 3, 4


@pytest.fixture(scope="module")
def sp():
    return import_spconv()


def random_sites(seed: int, density: float = 0.25) -> torch.Tensor:
    """(V, 4) int32 [b, i, j, k], contiguous (spconv misreads strided indices)."""
    g = torch.Generator().manual_seed(seed)
    occupied = torch.rand(BATCH, *SHAPE, generator=g) < density
    return occupied.nonzero().to(torch.int32).contiguous()


def to_dense(features: torch.Tensor, indices: torch.Tensor, shape) -> torch.Tensor:
    """(B, C, *shape) grid with the features at their sites and zeros elsewhere."""
    b, i, j, k = indices.long().T
    grid = torch.zeros(BATCH, *shape, features.shape[1], dtype=features.dtype)
    return grid.index_put((b, i, j, k), features).permute(0, 4, 1, 2, 3)


def at_sites(grid: torch.Tensor, indices: torch.Tensor) -> torch.Tensor:
    b, i, j, k = indices.long().T
    return grid.permute(0, 2, 3, 4, 1)[b, i, j, k]


def compare(sp_out, dense_out, feats, dense_feats, weight, dense_weight, seed):
    """Outputs, then the gradients of the same random projection of both outputs."""
    torch.testing.assert_close(sp_out, dense_out, rtol=0, atol=1e-12)
    g = torch.randn(
        sp_out.shape, generator=torch.Generator().manual_seed(seed), dtype=torch.float64
    )
    (sp_out * g).sum().backward()
    (dense_out * g).sum().backward()
    torch.testing.assert_close(feats.grad, dense_feats.grad, rtol=0, atol=1e-12)
    torch.testing.assert_close(weight.grad, dense_weight.grad, rtol=0, atol=1e-12)
    assert feats.grad.abs().sum() > 0 and weight.grad.abs().sum() > 0


def leaves(n: int, seed: int):
    f = torch.randn(n, CIN, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    return f.clone().requires_grad_(True), f.clone().requires_grad_(True)


def test_the_patch_returns_no_stream_without_cuda_and_is_applied_once(sp):
    from spconv.pytorch import ops

    patched = ops.get_current_stream
    assert ensure_spconv_cpu_backward() is sp and ops.get_current_stream is patched  # once
    assert hasattr(patched, "__wrapped__")  # spconv's own is kept for CUDA machines
    if not torch.cuda.is_available():
        assert patched() == 0


def test_submanifold_k3_matches_dense_conv3d(sp):
    indices = random_sites(0)
    feats, dense_feats = leaves(len(indices), 1)
    conv = sp.SubMConv3d(CIN, COUT, 3, bias=False, indice_key="s").double()
    out = conv(sp.SparseConvTensor(feats, indices, list(SHAPE), BATCH))
    assert torch.equal(out.indices, indices)  # submanifold: the input's sites
    w = conv.weight.detach().clone().requires_grad_(True)  # (out, k, k, k, in)
    dense = F.conv3d(to_dense(dense_feats, indices, SHAPE), w.permute(0, 4, 1, 2, 3), padding=1)
    compare(out.features, at_sites(dense, indices), feats, dense_feats, conv.weight, w, 2)


def test_strided_k2_matches_dense_conv3d_on_the_occupied_cells(sp):
    indices = random_sites(3)
    feats, dense_feats = leaves(len(indices), 4)
    conv = sp.SparseConv3d(CIN, COUT, 2, 2, bias=False, indice_key="d").double()
    out = conv(sp.SparseConvTensor(feats, indices, list(SHAPE), BATCH))
    cells = torch.unique(torch.cat([indices[:, :1], indices[:, 1:] // 2], 1), dim=0)
    assert out.spatial_shape == [s // 2 for s in SHAPE]
    assert torch.equal(torch.unique(out.indices, dim=0), cells)  # output = occupied 2×2×2 cells
    w = conv.weight.detach().clone().requires_grad_(True)
    dense = F.conv3d(to_dense(dense_feats, indices, SHAPE), w.permute(0, 4, 1, 2, 3), stride=2)
    compare(out.features, at_sites(dense, out.indices), feats, dense_feats, conv.weight, w, 5)


def test_inverse_k2_restores_the_finer_sites_and_matches_conv_transpose3d(sp):
    indices = random_sites(6)
    x = sp.SparseConvTensor(torch.zeros(len(indices), CIN, dtype=torch.float64), indices,
                            list(SHAPE), BATCH)  # fmt: skip
    coarse = sp.SparseConv3d(CIN, CIN, 2, 2, bias=False, indice_key="d").double()(x)
    feats, dense_feats = leaves(len(coarse.indices), 7)
    inverse = sp.SparseInverseConv3d(CIN, COUT, 2, indice_key="d", bias=False).double()
    out = inverse(coarse.replace_feature(feats))
    assert torch.equal(out.indices, indices) and out.spatial_shape == list(SHAPE)
    w = inverse.weight.detach().clone().requires_grad_(True)  # (out, k, k, k, in)
    coarse_shape = [s // 2 for s in SHAPE]
    dense = F.conv_transpose3d(to_dense(dense_feats, coarse.indices, coarse_shape),
                               w.permute(4, 0, 1, 2, 3), stride=2)  # fmt: skip
    compare(out.features, at_sites(dense, indices), feats, dense_feats, inverse.weight, w, 8)


@pytest.mark.skipif(torch.cuda.is_available(), reason="the bug is that of a CPU-only torch")
def test_without_the_patch_spconv_2_3_8_cannot_backpropagate_on_a_cpu_only_torch(sp, monkeypatch):
    """Why the patch exists (if a later spconv fixes its backward, the patch can go)."""
    from spconv.pytorch import ops

    monkeypatch.setattr(ops, "get_current_stream", ops.get_current_stream.__wrapped__)
    indices = random_sites(9)
    feats, _ = leaves(len(indices), 10)
    conv = sp.SubMConv3d(CIN, COUT, 3, bias=False, indice_key="s").double()
    out = conv(sp.SparseConvTensor(feats, indices, list(SHAPE), BATCH))  # forward works
    with pytest.raises((AssertionError, RuntimeError), match="CUDA"):
        out.features.sum().backward()
