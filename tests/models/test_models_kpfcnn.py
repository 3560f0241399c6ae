"""KP-FCNN: batch packing invariance, gradients to every parameter, feature taps, param groups."""

from __future__ import annotations

import numpy as np
import torch

from cgisnet.data.batch import collate_clouds
from cgisnet.losses import deformable_regularizer
from cgisnet.models import KPFCNN, offset_param_groups, preset

# The paper's architecture (deformable levels 2–4) at a narrow width and coarse grid: fast.
CFG = preset(
    "paper",
    first_features_dim=8,
    first_subsampling_dl_m=0.08,
    neighbor_limits=(20, 25, 60, 50, 30),
)


def room_cloud(n, seed):
    rng = np.random.default_rng(seed)
    floor = rng.uniform(0, 2, (n // 2, 3)) * [1, 1, 0.02]
    wall = rng.uniform(0, 2, (n - n // 2, 3)) * [1, 0.02, 0.7]
    xyz = np.concatenate([floor, wall]).astype(np.float32)
    feats = np.concatenate([np.ones((n, 1)), rng.uniform(0, 1, (n, 3))], 1).astype(np.float32)
    return xyz, feats, rng.integers(0, 20, n)


def test_batch_of_two_equals_each_alone():
    net = KPFCNN(CFG).eval()
    clouds = [room_cloud(700, 0), room_cloud(500, 1)]
    pyr = CFG.pyramid()
    both = collate_clouds(clouds, pyr)
    alone = [collate_clouds([c], pyr) for c in clouds]

    def run(batch):
        levels = net.encode(batch)
        return levels, net.head_softmax(net.head_mlp(net.decoder(levels, batch)))

    with torch.no_grad():
        levels_both, logits_both = run(both)
        for i, single in enumerate(alone):
            levels, logits = run(single)
            for lv, (f_both, f) in enumerate(zip(levels_both, levels, strict=True)):
                rows = both.cloud_slices(lv)[i]
                torch.testing.assert_close(f_both[rows], f, rtol=1e-4, atol=1e-5)
            rows = both.cloud_slices(0)[i]
            torch.testing.assert_close(logits_both[rows], logits, rtol=1e-4, atol=1e-5)
    dims = [f.shape[1] for f in levels_both]
    assert dims == net.encoder.level_dims == [8, 16, 32, 64, 128]
    assert logits_both.shape == (1200, 20)


def test_gradients_reach_every_learnable_parameter():
    net = KPFCNN(CFG).train()
    batch = collate_clouds(
        [room_cloud(600, 2), room_cloud(400, 3)],
        CFG.pyramid(True),
        [np.random.default_rng(0), np.random.default_rng(1)],
    )
    with torch.no_grad():  # make offsets non-trivial so every term is active
        for name, p in net.named_parameters():
            if name.endswith("offset_bias"):
                p.uniform_(-0.3, 0.3)
    logits = net(batch)
    loss = torch.nn.functional.cross_entropy(logits, batch.labels) + deformable_regularizer(net)
    loss.backward()
    missing = [
        n
        for n, p in net.named_parameters()
        if p.requires_grad and (p.grad is None or not torch.any(p.grad != 0))
    ]
    assert missing == []
    assert any("offset_conv" in n for n, _ in net.named_parameters())
    assert all(torch.isfinite(p.grad).all() for p in net.parameters())


def test_offset_parameters_get_a_tenth_of_the_learning_rate():
    net = KPFCNN(CFG)
    groups = offset_param_groups(net, lr=1e-2, deform_lr_factor=CFG.deform_lr_factor)
    assert [g["lr"] for g in groups] == [1e-2, 1e-3]
    offsets = {id(p) for p in groups[1]["params"]}
    names = {n for n, p in net.named_parameters() if id(p) in offsets}
    assert names and all("offset" in n for n in names)
    assert any(n.endswith("offset_bias") for n in names)
    assert any(n.endswith("offset_conv.weights") for n in names)
    assert sum(len(g["params"]) for g in groups) == len(list(net.parameters()))
    torch.optim.SGD(groups, lr=1e-2, momentum=0.98, weight_decay=1e-3)  # accepted as is


def test_logits_leaky_relu_switch():
    batch = collate_clouds([room_cloud(300, 4)], CFG.pyramid())
    net = KPFCNN(CFG).eval()
    assert KPFCNN(preset("small", relu_on_logits=False)).head_softmax.no_relu is not False
    with torch.no_grad():
        on = net(batch)
        net.head_softmax.no_relu = True  # what relu_on_logits=False builds
        off = net(batch)
    neg = off < 0
    assert neg.any()
    torch.testing.assert_close(on[neg], 0.1 * off[neg])
    torch.testing.assert_close(on[~neg], off[~neg])
