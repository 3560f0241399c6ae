"""Blocks: widths, BatchNorm on a single point, strided geometry, block-name parsing."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from cgisnet.data.batch import collate_clouds
from cgisnet.kpconv.blocks import (
    BatchNormBlock,
    ResnetBottleneckBlock,
    SimpleBlock,
    UnaryBlock,
    parse_block_name,
)
from cgisnet.kpconv.pyramid import PyramidConfig


def tiny_batch(n=300, seed=0):
    rng = np.random.default_rng(seed)
    xyz = (rng.uniform(0, 0.6, (n, 3)) * [1, 1, 0.1]).astype(np.float32)
    cfg = PyramidConfig(num_levels=2, deformable_levels=(False, False), deformable_pools=(False,))
    return collate_clouds([(xyz, np.ones((n, 1), np.float32))], cfg)


def test_batch_norm_handles_a_single_point_in_training():
    bn = BatchNormBlock(4, True, 0.02).train()
    out = bn(torch.randn(1, 4))
    assert out.shape == (1, 4) and torch.isfinite(out).all()
    assert torch.equal(bn.batch_norm.running_mean, torch.zeros(4))  # untouched
    bn(torch.randn(8, 4) + 5.0)
    torch.testing.assert_close(bn.batch_norm.running_mean, torch.full((4,), 0.1), atol=0.02, rtol=0)


def test_unary_without_bn_has_zero_bias_and_leaky_relu():
    block = UnaryBlock(3, 2, use_batch_norm=False, bn_momentum=0.0)
    assert torch.equal(block.batch_norm.bias, torch.zeros(2))
    x = torch.randn(5, 3)
    ref = torch.nn.functional.leaky_relu(x @ block.mlp.weight.t(), 0.1)
    torch.testing.assert_close(block(x), ref)


def test_simple_and_resnet_block_shapes():
    batch = tiny_batch()
    n0, n1 = (len(p) for p in batch.points)
    simple = SimpleBlock(1, 16, 0.1, 0.04, level=0)
    x = simple(batch.features, batch)
    assert x.shape == (n0, 8)
    res = ResnetBottleneckBlock(8, 16, 0.1, 0.04, level=0)
    assert isinstance(res.unary1, UnaryBlock) and isinstance(res.unary_shortcut, UnaryBlock)
    y = res(x, batch)
    assert y.shape == (n0, 16)
    strided = ResnetBottleneckBlock(16, 16, 0.1, 0.04, level=0, strided=True)
    assert isinstance(strided.unary_shortcut, torch.nn.Identity)
    assert strided(y, batch).shape == (n1, 16)
    same = ResnetBottleneckBlock(4, 16, 0.1, 0.04, level=0)
    assert isinstance(same.unary1, torch.nn.Identity)  # in == out/4


def test_parse_block_name():
    assert parse_block_name("resnetb_deformable_strided") == ("resnetb", True, True)
    assert parse_block_name("simple") == ("simple", False, False)
    assert parse_block_name("nearest_upsample") == ("nearest", False, False)
    for bad in ("resnetb_strided_deformable", "resnet", "unary_strided", "max_pool"):
        with pytest.raises(ValueError, match="unknown block"):
            parse_block_name(bad)
