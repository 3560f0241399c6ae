"""KPConvBatch and the collate: the packing convention, shadow indices, errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from cgisnet.data.batch import Collate, KPConvBatch, collate_clouds
from cgisnet.kpconv.pyramid import PyramidConfig

CFG = PyramidConfig(
    num_levels=3,
    deformable_levels=(False, False, True),
    deformable_pools=(False, True),
    neighbor_limits=(20, 25, 40),
)


def cloud(n, seed):
    rng = np.random.default_rng(seed)
    xyz = (rng.uniform(0, 1, (n, 3)) * [1, 1, 0.1]).astype(np.float32)
    feats = np.concatenate([np.ones((n, 1)), rng.uniform(0, 1, (n, 3))], 1).astype(np.float32)
    return xyz, feats, rng.integers(0, 20, n)


def test_two_clouds_pack_as_each_alone_shifted():
    a, b = cloud(300, 0), cloud(200, 1)
    both = collate_clouds([a, b], CFG)
    alone = [collate_clouds([c], CFG) for c in (a, b)]
    assert both.num_clouds == 2 and both.num_levels == 3
    for lv in range(3):
        na, nb = (int(x.lengths[lv][0]) for x in alone)
        assert both.lengths[lv].tolist() == [na, nb]
        torch.testing.assert_close(both.points[lv], torch.cat([x.points[lv] for x in alone]))
        shadow = na + nb
        rows = [both.neighbors[lv][:na], both.neighbors[lv][na:]]
        mats = [x.neighbors[lv] for x in alone]
        for row_block, mat, n_s, off in zip(rows, mats, (na, nb), (0, na), strict=True):
            width = mat.shape[1]
            expected = torch.where(mat == n_s, shadow, mat + off)
            assert torch.equal(row_block[:, :width], expected)
            assert torch.all(row_block[:, width:] == shadow)
    for lv in range(2):
        n_l = int(both.lengths[lv].sum())
        n_next = int(both.lengths[lv + 1].sum())
        assert both.pools[lv].shape[0] == n_next and both.pools[lv].max() <= n_l
        assert both.upsamples[lv].shape[0] == n_l and both.upsamples[lv].max() <= n_next
        # Pools never cross clouds: cloud a's pooled points only see cloud a's support rows.
        first = both.pools[lv][: int(both.lengths[lv + 1][0])]
        assert torch.all((first < int(both.lengths[lv][0])) | (first == n_l))
    assert both.pools[2].shape == (0, 1) and both.upsamples[2].shape == (0, 1)
    torch.testing.assert_close(both.features, torch.cat([x.features for x in alone]))
    assert both.labels.dtype == torch.int64 and both.labels.shape == (500,)


def test_to_and_slices():
    batch = collate_clouds([cloud(100, 2), cloud(50, 3)], CFG)
    moved = batch.to("cpu")
    assert isinstance(moved, KPConvBatch) and moved is not batch
    assert [s.stop - s.start for s in batch.cloud_slices(0)] == [100, 50]
    with pytest.raises(AttributeError):
        batch.features = None  # frozen


def test_collate_errors_name_the_item():
    xyz, feats, labels = cloud(10, 4)
    with pytest.raises(ValueError, match="item 1: features"):
        collate_clouds([(xyz, feats), (xyz, feats[:5])], CFG)
    with pytest.raises(ValueError, match="either every batch item has labels"):
        collate_clouds([(xyz, feats, labels), (xyz, feats)], CFG)
    with pytest.raises(ValueError, match="item 0: xyz"):
        collate_clouds([(xyz[:, :2], feats)], CFG)
    with pytest.raises(ValueError, match="empty batch"):
        collate_clouds([], CFG)


def test_collate_draws_rotations_from_the_samples_seeds():
    from cgisnet.data.inputs import Sample

    def items(seed0: int) -> list:
        return [
            Sample(xyz=c[0], rgb=None, features=c[1], seed=seed0 + s)
            for s, c in enumerate(cloud(120, s) for s in range(4))
        ]

    collate = Collate(PyramidConfig(**{**CFG.__dict__, "random_grid_rotation": True}))

    def run(seed0: int, workers: int):
        loader = torch.utils.data.DataLoader(
            items(seed0), batch_size=2, collate_fn=collate, num_workers=workers
        )
        return [b.points[1] for b in loader]

    first, second = run(0, 0), run(0, 1)
    assert all(torch.equal(x, y) for x, y in zip(first, second, strict=True))
    assert not torch.equal(run(7, 0)[0], first[0])  # other seeds, other grids
    plain = collate_clouds(items(0)[:2], CFG)
    assert not torch.equal(first[0], plain.points[1])  # the grid really was rotated
