"""DH3D's point operations and layers against their plain formulas, computed in loops."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from cgisnet.methods.dh3d.layers import (
    ConvPointSet,
    FlexConv,
    SEBlock,
    _fps_torch,
    farthest_point_sample,
    flex_pool,
    gather,
    interpolate,
    knn,
    knn_brute_force,
    nearest_to_centroid,
    point_batch_norm,
    three_nn,
)


def _cloud(b: int, n: int, seed: int) -> torch.Tensor:
    return torch.from_numpy(np.random.default_rng(seed).normal(size=(b, n, 3)).astype(np.float32))


def _loop_knn(query: np.ndarray, ref: np.ndarray, k: int) -> np.ndarray:
    """Per query: the k smallest float64 distances, by a full sort."""
    out = np.empty((len(query), k), np.int64)
    for i, q in enumerate(query.astype(np.float64)):
        d = [sum((q[p] - float(r[p])) ** 2 for p in range(3)) for r in ref]
        out[i] = np.argsort(d, kind="stable")[:k]
    return out


def _loop_fps(xyz: np.ndarray, m: int, start: int) -> list[int]:
    chosen = [start]
    for _ in range(m - 1):
        far = max(range(len(xyz)), key=lambda j: (min(float(((xyz[j] - xyz[c]) ** 2).sum())
                                                      for c in chosen), -j))  # fmt: skip
        chosen.append(far)
    return chosen


def test_gather_is_a_per_cloud_row_lookup() -> None:
    x = torch.randn(2, 5, 3)
    index = torch.tensor([[[4, 0], [1, 1]], [[2, 3], [0, 4]]])
    out = gather(x, index)
    for b in range(2):
        for i in range(2):
            for j in range(2):
                assert torch.equal(out[b, i, j], x[b, index[b, i, j]])


@pytest.mark.parametrize("backend", [knn, knn_brute_force])
def test_knn_matches_a_full_sort(backend) -> None:
    ref, query = _cloud(2, 60, 0), _cloud(2, 17, 1)
    got = backend(query, ref, 5)
    for b in range(2):
        assert np.array_equal(got[b].numpy(), _loop_knn(query[b].numpy(), ref[b].numpy(), 5))
    self_nn = backend(ref, ref, 3)  # on its own cloud, a point is its own nearest neighbour
    assert torch.equal(self_nn[:, :, 0], torch.arange(60).expand(2, 60))


def test_knn_brute_force_chunks_agree() -> None:
    ref = _cloud(1, 50, 2)
    whole = knn_brute_force(ref, ref, 4)
    assert torch.equal(knn_brute_force(ref, ref, 4, chunk_elements=60), whole)  # 1 row a chunk


def test_knn_refuses_more_neighbours_than_points() -> None:
    with pytest.raises(ValueError, match="k = 9"):
        knn(_cloud(1, 8, 0), _cloud(1, 8, 0), 9)


def test_farthest_point_sampling_matches_a_loop() -> None:
    xyz = _cloud(2, 40, 3)
    start = nearest_to_centroid(xyz)
    for b in range(2):
        centre = xyz[b].numpy().astype(np.float64).mean(axis=0)
        assert int(start[b]) == int(((xyz[b].numpy() - centre) ** 2).sum(axis=1).argmin())
    got = farthest_point_sample(xyz, 12)  # the CPU (numpy) path, from the centroid's point
    other = _fps_torch(xyz, 12, start)  # the path used off the CPU
    for b in range(2):
        expected = _loop_fps(xyz[b].numpy(), 12, int(start[b]))
        assert got[b].tolist() == expected
        assert other[b].tolist() == expected
    with pytest.raises(ValueError, match="13 points from a cloud of 12"):
        farthest_point_sample(_cloud(1, 12, 0), 13)


def test_farthest_point_sampling_ignores_point_order() -> None:
    xyz = _cloud(1, 64, 4)
    perm = torch.randperm(64, generator=torch.Generator().manual_seed(0))
    chosen = farthest_point_sample(xyz, 16)[0]
    chosen_perm = farthest_point_sample(xyz[:, perm], 16)[0]
    assert torch.equal(perm[chosen_perm], chosen)  # the same points, in the same order


def test_three_nn_interpolation_matches_a_loop() -> None:
    xyz, samples = _cloud(2, 30, 5), _cloud(2, 9, 6)
    samples[1, 4] = xyz[1, 7]  # a point on a sample takes (almost) all of its weight
    features = torch.randn(2, 9, 4)
    index, weight = three_nn(xyz, samples)
    out = interpolate(features, index, weight).numpy()
    x, s, f = xyz.numpy().astype(np.float64), samples.numpy(), features.numpy()
    for b in range(2):
        nn3 = _loop_knn(x[b], s[b], 3)
        assert np.array_equal(index[b].numpy(), nn3)
        for n in range(30):
            d2 = [max(float(((x[b, n] - s[b, j]) ** 2).sum()), 1e-10) for j in nn3[n]]
            w = [1 / d for d in d2]
            expected = sum(w[i] / sum(w) * f[b, nn3[n][i]] for i in range(3))
            np.testing.assert_allclose(out[b, n], expected, rtol=1e-5, atol=1e-6)
    assert float(weight[1, 7, 0]) > 1 - 1e-6


def _neighbourhoods(xyz: torch.Tensor, k: int) -> torch.Tensor:
    return knn(xyz, xyz, k)


def test_flexconv_is_the_kernels_double_sum() -> None:
    torch.manual_seed(0)
    xyz, cin, cout, k = _cloud(2, 20, 7), 3, 5, 4
    nb = _neighbourhoods(xyz, k)
    f = torch.randn(2, 20, cin)
    conv = FlexConv(cin, cout)
    with torch.no_grad():  # the init zeroes B and the bias: make every term count
        conv.linear.weight.normal_()
        conv.linear.bias.normal_()
        out = conv(f, xyz, nb)
        bias_w, theta = conv.position_bias.numpy(), conv.position_theta.numpy()
    b_out, x, feats, y_got = conv.linear.bias.detach().numpy(), xyz.numpy(), f.numpy(), out.numpy()
    assert bias_w.shape == (cin, cout) and theta.shape == (3, cin, cout)
    for b in range(2):
        for n in range(20):
            for o in range(cout):
                y = float(b_out[o])
                for kk in nb[b, n].tolist():
                    for i in range(cin):
                        w = float(bias_w[i, o])
                        for p in range(3):
                            w += float(theta[p, i, o]) * float(x[b, kk, p] - x[b, n, p])
                        y += float(feats[b, kk, i]) * w
                assert abs(float(y_got[b, n, o]) - y) < 1e-4 * max(1.0, abs(y))


def test_flexconv_init_follows_dh3d() -> None:
    conv = FlexConv(8, 16)
    theta = conv.position_theta.detach().abs()
    assert torch.count_nonzero(conv.position_bias) == 0
    assert torch.count_nonzero(conv.linear.bias) == 0
    bound = (6 / (3 * 8 + 3 * 16)) ** 0.5
    assert 0.5 * bound < float(theta.max()) <= bound


def test_conv_pointset_is_theta_of_summed_differences() -> None:
    torch.manual_seed(1)
    xyz, k = _cloud(1, 15, 8), 4
    nb = _neighbourhoods(xyz, k)
    f = torch.randn(1, 15, 6)
    conv = ConvPointSet(6, 3)
    with torch.no_grad():
        out = conv(f, nb).numpy()
    theta, bias = conv.linear.weight.detach().numpy().T, conv.linear.bias.detach().numpy()
    x = f.numpy()
    for n in range(15):
        diff = sum(x[0, kk] - x[0, n] for kk in nb[0, n].tolist())
        np.testing.assert_allclose(out[0, n], diff @ theta + bias, rtol=1e-5, atol=1e-5)


def test_flex_pool_is_the_neighbourhood_max() -> None:
    xyz = _cloud(2, 12, 9)
    nb = _neighbourhoods(xyz, 3)
    f = torch.randn(2, 12, 4)
    out = flex_pool(f, nb)
    for b in range(2):
        for n in range(12):
            for c in range(4):
                assert float(out[b, n, c]) == max(float(f[b, kk, c]) for kk in nb[b, n].tolist())


def test_se_block_is_the_squeeze_excitation_residual() -> None:
    torch.manual_seed(2)
    xyz = _cloud(1, 10, 10)
    nb = _neighbourhoods(xyz, 3)
    x = torch.randn(1, 10, 8)
    se = SEBlock(8, reduction=4)
    with torch.no_grad():
        out = se(x, nb).numpy()
    w1, b1, w2, b2 = (p.detach().numpy() for p in (se.squeeze.weight, se.squeeze.bias,
                                                   se.excite.weight, se.excite.bias))  # fmt: skip
    v = x.numpy()
    for n in range(10):
        pooled = np.max([v[0, kk] for kk in nb[0, n].tolist()], axis=0)
        s = 1 / (1 + np.exp(-(w2 @ np.maximum(w1 @ pooled + b1, 0) + b2)))
        np.testing.assert_allclose(out[0, n], np.maximum(v[0, n] + v[0, n] * s, 0), rtol=1e-5,
                                   atol=1e-6)  # fmt: skip
    with pytest.raises(ValueError, match="divide"):
        SEBlock(10, reduction=4)


def test_point_batch_norm_pools_every_point_of_every_cloud() -> None:
    bn = torch.nn.BatchNorm1d(3)
    x = torch.randn(2, 7, 3) * 3 + 1
    with torch.no_grad():
        out = point_batch_norm(bn, x).reshape(14, 3).numpy()
    flat = x.reshape(14, 3).numpy().astype(np.float64)
    expected = (flat - flat.mean(0)) / np.sqrt(flat.var(0) + bn.eps)
    np.testing.assert_allclose(out, expected, rtol=1e-5, atol=1e-5)
