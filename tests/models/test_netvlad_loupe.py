"""NetVLADLoupe and context gating against docs/paper.md K3.2 written as plain loops."""

from __future__ import annotations

import math

import pytest
import torch

from cgisnet.models.netvlad_loupe import ContextGating, NetVLADLoupe

EPS = 1e-5  # BatchNorm1d's default


def batch_norm_by_loops(rows: list[list[float]], bn, training: bool) -> list[list[float]]:
    """BatchNorm1d of a list of rows: batch statistics (biased variance) in training, else running."""
    n, c = len(rows), len(rows[0])
    out = [[0.0] * c for _ in range(n)]
    for j in range(c):
        if training:
            mean = sum(r[j] for r in rows) / n
            var = sum((r[j] - mean) ** 2 for r in rows) / n
        else:
            mean, var = float(bn.running_mean[j]), float(bn.running_var[j])
        for i in range(n):
            norm = (rows[i][j] - mean) / math.sqrt(var + EPS)
            out[i][j] = norm * float(bn.weight[j].detach()) + float(bn.bias[j].detach())
    return out


@torch.no_grad()
def loupe_by_loops(net: NetVLADLoupe, x: torch.Tensor, weights, training: bool):
    """The loupe on a batch (B, N, D), with Python loops over clouds, points, clusters, dims."""
    b, n, d = x.shape
    k, m = net.num_clusters, net.output_dim
    w1 = net.cluster_weights.double().tolist()
    c2 = net.cluster_weights2.double().tolist()
    h = net.hidden1_weights.double().tolist()
    xs = x.double().tolist()
    logits = [
        [sum(xs[c][i][dd] * w1[dd][j] for dd in range(d)) for j in range(k)]
        for c in range(b)
        for i in range(n)
    ]
    logits = batch_norm_by_loops(logits, net.bn1, training)
    outs = []
    for c in range(b):
        act = []
        for i in range(n):
            z = logits[c * n + i]
            top = max(z)
            e = [math.exp(v - top) for v in z]
            wi = 1.0 if weights is None else float(weights[c, i])
            act.append([v / sum(e) * wi for v in e])
        vlad = [[0.0] * k for _ in range(d)]
        for j in range(k):
            mass = sum(act[i][j] for i in range(n))
            for dd in range(d):
                vlad[dd][j] = sum(act[i][j] * xs[c][i][dd] for i in range(n)) - mass * c2[dd][j]
            norm = math.sqrt(sum(vlad[dd][j] ** 2 for dd in range(d)))
            for dd in range(d):
                vlad[dd][j] /= norm
        flat = [vlad[dd][j] for dd in range(d) for j in range(k)]
        norm = math.sqrt(sum(v * v for v in flat))
        flat = [v / norm for v in flat]
        outs.append([sum(flat[t] * h[t][o] for t in range(d * k)) for o in range(m)])
    outs = batch_norm_by_loops(outs, net.bn2, training)
    g = net.gating.gating_weights.double().tolist()
    gates = [[sum(v[t] * g[t][o] for t in range(m)) for o in range(m)] for v in outs]
    gates = batch_norm_by_loops(gates, net.gating.bn, training)
    return torch.tensor(
        [
            [v[o] / (1 + math.exp(-gt[o])) for o in range(m)]
            for v, gt in zip(outs, gates, strict=True)
        ]
    )


def randomise_batch_norms(net: torch.nn.Module, seed: int) -> None:
    """Non-trivial affine parameters and running statistics, so the test sees every term."""
    g = torch.Generator().manual_seed(seed)
    for mod in net.modules():
        if isinstance(mod, torch.nn.BatchNorm1d):
            c = mod.num_features
            mod.weight.data = 0.5 + torch.rand(c, generator=g)
            mod.bias.data = torch.randn(c, generator=g) * 0.3
            mod.running_mean = torch.randn(c, generator=g) * 0.2
            mod.running_var = 0.5 + torch.rand(c, generator=g)


@pytest.mark.parametrize("training", [False, True])
@pytest.mark.parametrize("with_weights", [False, True])
def test_loupe_matches_loops(training, with_weights):
    torch.manual_seed(0)
    net = NetVLADLoupe(feature_dim=5, num_clusters=3, output_dim=4)
    randomise_batch_norms(net, seed=1)
    net.train(training)
    x = torch.randn(3, 7, 5)
    weights = torch.rand(3, 7) if with_weights else None
    with torch.no_grad():
        got = net(x, weights).double()
    torch.testing.assert_close(
        got, loupe_by_loops(net, x, weights, training).double(), atol=2e-5, rtol=2e-5
    )


def test_context_gating_matches_formula_without_batch_norm():
    torch.manual_seed(2)
    gate = ContextGating(3, add_batch_norm=False)
    v = torch.randn(2, 3)
    g, b = gate.gating_weights.tolist(), gate.gating_biases.tolist()
    want = [
        [
            row[o] / (1 + math.exp(-(sum(row[t] * g[t][o] for t in range(3)) + b[o])))
            for o in range(3)
        ]
        for row in v.tolist()
    ]
    torch.testing.assert_close(gate(v), torch.tensor(want), atol=1e-6, rtol=1e-5)


@torch.no_grad()
def test_loupe_order_and_batch_independent_in_eval_mode_and_final_l2():
    torch.manual_seed(3)
    net = NetVLADLoupe(feature_dim=6, num_clusters=4, output_dim=5, final_l2=True).eval()
    randomise_batch_norms(net, seed=4)
    x = torch.randn(2, 11, 6)
    both = net(x)
    torch.testing.assert_close(both.norm(dim=1), torch.ones(2))
    torch.testing.assert_close(net(x[1:])[0], both[1], atol=1e-6, rtol=1e-5)
    perm = torch.randperm(11)
    torch.testing.assert_close(net(x[:, perm])[0], both[0], atol=1e-6, rtol=1e-5)


@torch.no_grad()
def test_unit_weights_equal_no_weights_and_zero_weight_drops_a_point():
    torch.manual_seed(5)
    net = NetVLADLoupe(feature_dim=4, num_clusters=3, output_dim=3, add_batch_norm=False)
    x = torch.randn(1, 6, 4)
    torch.testing.assert_close(net(x, torch.ones(1, 6)), net(x))
    w = torch.ones(1, 6)
    w[0, 2] = 0.0  # without BatchNorm the assignment of one point does not depend on the others
    keep = [0, 1, 3, 4, 5]
    torch.testing.assert_close(net(x, w), net(x[:, keep]), atol=1e-6, rtol=1e-5)


def test_loupe_rejects_bad_shapes():
    net = NetVLADLoupe(feature_dim=4, num_clusters=2, output_dim=3)
    with pytest.raises(ValueError, match="expected features"):
        net(torch.randn(2, 5, 3))
    with pytest.raises(ValueError, match="weights must have shape"):
        net(torch.randn(2, 5, 4), torch.ones(2, 4))
    with pytest.raises(ValueError, match=">= 1"):
        NetVLADLoupe(feature_dim=0)
