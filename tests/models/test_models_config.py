"""KPConvConfig presets: the paper's blocks, widths, radii and parameter count (docs/paper.md A.1–A.3)."""

from __future__ import annotations

import pytest
import torch

from cgisnet.kpconv.blocks import ResnetBottleneckBlock, SimpleBlock, UnaryBlock
from cgisnet.models import KPFCNN, PRESETS, KPConvConfig, preset


def test_paper_encoder_blocks_and_widths():
    net = KPFCNN(PRESETS["paper"])
    expected = [
        ("simple", 4, 32, 0), ("resnetb", 32, 64, 0), ("resnetb_strided", 64, 64, 0),
        ("resnetb", 64, 128, 1), ("resnetb", 128, 128, 1), ("resnetb_strided", 128, 128, 1),
        ("resnetb_deformable", 128, 256, 2), ("resnetb_deformable", 256, 256, 2),
        ("resnetb_deformable_strided", 256, 256, 2),
        ("resnetb_deformable", 256, 512, 3), ("resnetb_deformable", 512, 512, 3),
        ("resnetb_deformable_strided", 512, 512, 3),
        ("resnetb_deformable", 512, 1024, 4), ("resnetb_deformable", 1024, 1024, 4),
    ]  # fmt: skip
    for block, (name, c_in, c_out, level) in zip(net.encoder.blocks, expected, strict=True):
        assert block.level == level
        assert block.kpconv.deformable == ("deformable" in name)
        assert block.strided == ("strided" in name)
        assert isinstance(block, SimpleBlock if name == "simple" else ResnetBottleneckBlock)
        if name == "simple":
            assert (block.kpconv.in_channels, block.kpconv.out_channels) == (4, 32)
        else:
            assert block.unary2.mlp.out_features == c_out
            assert block.kpconv.in_channels == c_out // 4
            in_dim = block.unary1.mlp.in_features if isinstance(block.unary1, UnaryBlock) else None
            assert in_dim in (c_in, None)
        dl = 0.04 * 2**level
        assert block.kpconv.radius_m == pytest.approx(2.5 * dl)
        assert block.kpconv.sigma_m == pytest.approx(dl)
        if block.kpconv.deformable:
            assert block.kpconv.offset_conv.out_channels == 45
    assert net.encoder.level_dims == [64, 128, 256, 512, 1024]
    unaries = [b.mlp for b in net.decoder.blocks if isinstance(b, UnaryBlock)]
    assert [(u.in_features, u.out_features) for u in unaries] == [
        (1536, 512),
        (768, 256),
        (384, 128),
        (192, 64),
    ]
    assert (net.head_mlp.mlp.in_features, net.head_mlp.mlp.out_features) == (64, 64)
    assert net.head_softmax.mlp.out_features == 20
    assert not net.head_softmax.no_relu  # LeakyReLU on the logits, as [CGiS]
    assert not net.head_mlp.batch_norm.use_batch_norm
    bn = net.encoder.blocks[1].batch_norm_conv.batch_norm
    assert bn.momentum == pytest.approx(0.02)
    total = sum(p.numel() for p in net.parameters())
    encoder = sum(p.numel() for p in net.encoder.parameters())
    assert total == pytest.approx(6.84e6, rel=0.005)  # docs/paper.md A.3's hand count
    assert encoder == pytest.approx(5.79e6, rel=0.005)


def test_paper_pyramid_geometry():
    pyr = PRESETS["paper"].pyramid()
    assert pyr.deformable_levels == (False, False, True, True, True)
    assert pyr.deformable_pools == (False, False, True, True)
    assert not pyr.random_grid_rotation and PRESETS["paper"].pyramid(True).random_grid_rotation


def test_small_preset_and_validation():
    small = PRESETS["small"]
    assert small.num_levels == 5
    assert small.pyramid().deformable_levels == (False, False, False, False, True)
    net = KPFCNN(small)
    assert sum(p.numel() for p in net.parameters()) < 600_000
    assert net.encoder.level_dims == [16, 32, 64, 128, 256]
    with pytest.raises(ValueError, match="in_features_dim"):
        KPConvConfig(in_features_dim=5)
    with pytest.raises(ValueError, match="unknown block"):
        KPConvConfig(encoder_blocks=("simple", "pool"))
    with pytest.raises(KeyError, match="unknown KPConv preset"):
        preset("huge")
    with pytest.raises(TypeError):
        preset("small", not_a_field=1)
    assert preset("paper", in_features_dim=1).in_features_dim == 1


def test_model_is_a_function_of_its_config():
    cfg = preset("small", first_features_dim=8)
    a, b, c = KPFCNN(cfg), KPFCNN(cfg), KPFCNN(preset("small", first_features_dim=8, seed=1))
    sa, sb, sc = a.state_dict(), b.state_dict(), c.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not torch.equal(
        sa["encoder.blocks.0.kpconv.weights"], sc["encoder.blocks.0.kpconv.weights"]
    )
    kp = [k for k in sa if k.endswith("kernel_points")]
    assert not torch.equal(sa[kp[0]], sa[kp[1]])  # every KPConv has its own orientation
