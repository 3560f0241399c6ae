"""KeyframeClouds: loads exactly what the PLYs hold; transforms (re-grid, seeded point cap) and
the seeded collate are pure functions of (seed, epoch, index), whatever the worker count."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from cgisnet.build import BuildConfig, cloud_path, load_manifest, read_cloud_ply, run_build
from cgisnet.data.clouds import (
    CloudTransform,
    KeyframeClouds,
    SeededCollate,
    random_point_cap,
    regrid,
    sizes_after_transform,
)
from cgisnet.models import preset
from cgisnet.scannet.labels import BENCHMARK_NYU40_IDS


@pytest.fixture(scope="module")
def build(tiny_world, tmp_path_factory):
    out = tmp_path_factory.mktemp("clouds_build")
    run_build(tiny_world, out, BuildConfig())
    return out


def test_items_hold_the_stored_cloud_features_and_targets(build):
    manifest = load_manifest(build)
    ds = KeyframeClouds(build, "train", in_features_dim=4)
    assert [kf["id"] for kf in ds.keyframes] == [
        kf["id"] for kf in manifest["keyframes"] if kf["split"] == "train"
    ]
    for i in range(len(ds)):
        cloud = read_cloud_ply(cloud_path(build, ds.keyframes[i]))
        item = ds[i]
        np.testing.assert_array_equal(item.xyz, cloud.xyz)
        assert item.features.dtype == np.float32 and item.features.shape == (len(cloud.xyz), 4)
        np.testing.assert_array_equal(item.features[:, 0], 1.0)
        np.testing.assert_allclose(item.features[:, 1:], cloud.rgb / 255.0, rtol=1e-6)
        # Plain loop: index in the sorted ScanNet-20 list, -1 for 0 / anything else.
        want = [
            BENCHMARK_NYU40_IDS.index(v) if v in BENCHMARK_NYU40_IDS else -1 for v in cloud.label
        ]
        np.testing.assert_array_equal(item.labels, want)
        assert item.labels.dtype == np.int64 and item.index == i
    assert ds.stored_sizes().tolist() == [len(ds[i].xyz) for i in range(len(ds))]
    assert (np.concatenate([ds[i].labels for i in range(len(ds))]) >= 0).any()
    plain = KeyframeClouds(build, "train", in_features_dim=1)[0]
    assert plain.features.shape == (len(plain.xyz), 1) and (plain.features == 1).all()
    with pytest.raises(ValueError, match="in_features_dim"):
        KeyframeClouds(build, "train", in_features_dim=3)


def reference_regrid(xyz, feats, labels, dl):
    """Dict-of-voxels loop: barycentre, mean features, most frequent label (ties: smallest)."""
    origin = np.floor(xyz.astype(np.float64).min(axis=0) / dl) * dl
    cells: dict[tuple, list[int]] = {}
    for i, p in enumerate(xyz.astype(np.float64)):
        cells.setdefault(tuple(np.floor((p - origin) / dl).astype(int)), []).append(i)
    out = []
    for key in sorted(cells):
        idx = cells[key]
        values, counts = np.unique(labels[idx], return_counts=True)
        out.append(
            (xyz[idx].astype(np.float64).mean(0), feats[idx].mean(0), values[counts.argmax()])
        )
    return (
        np.array([o[0] for o in out]),
        np.array([o[1] for o in out]),
        np.array([o[2] for o in out]),
    )


def test_regrid_only_when_coarser_and_matches_a_voxel_loop(build):
    stored = KeyframeClouds(build, "val", grid_m=0.04)
    assert stored.transform.grid_m is None  # the stored grid already: nothing to do
    coarse = KeyframeClouds(build, "val", grid_m=0.08)
    raw, item = coarse.load(1), coarse[1]
    assert len(item.xyz) < len(raw.xyz)
    want_xyz, want_f, want_l = reference_regrid(raw.xyz, raw.features, raw.labels, 0.08)
    np.testing.assert_allclose(item.xyz, want_xyz, atol=1e-5)
    np.testing.assert_allclose(item.features, want_f, atol=1e-5)
    np.testing.assert_array_equal(item.labels, want_l)
    np.testing.assert_array_equal(regrid(raw, 0.08).xyz, item.xyz)
    assert sizes_after_transform(coarse).tolist() == [
        len(coarse[i].xyz) for i in range(len(coarse))
    ]


def test_point_cap_is_a_seeded_subset_per_epoch_and_index(build):
    ds = KeyframeClouds(build, "train", max_points=500, seed=3)
    raw = ds.load(2)
    first = ds[2]
    assert len(first.xyz) == 500
    rows = {tuple(r) for r in raw.xyz.tolist()}
    assert all(tuple(r) in rows for r in first.xyz.tolist())  # a subset of the stored points
    np.testing.assert_array_equal(ds[2].xyz, first.xyz)  # same (seed, epoch, index)
    ds.set_epoch(1)
    assert not np.array_equal(ds[2].xyz, first.xyz)  # a new draw each epoch
    ds.set_epoch(0)
    np.testing.assert_array_equal(ds[2].xyz, first.xyz)
    small = random_point_cap(raw, 10**9, np.random.default_rng(0))
    assert small is raw
    none = CloudTransform()(raw, np.random.default_rng(0))
    assert none is raw


def batches_of(ds, num_workers):
    loader = torch.utils.data.DataLoader(
        ds,
        batch_size=3,
        num_workers=num_workers,
        collate_fn=SeededCollate(preset("small").pyramid(random_grid_rotation=True)),
    )
    return list(loader)


def test_batches_do_not_depend_on_worker_count(build):
    ds = KeyframeClouds(build, "train", grid_m=0.08, max_points=700, seed=1)
    ds.set_epoch(4)
    alone, workers = batches_of(ds, 0), batches_of(ds, 2)
    assert len(alone) == len(workers) == 3
    for a, b in zip(alone, workers, strict=True):
        for lv in range(a.num_levels):
            assert torch.equal(a.points[lv], b.points[lv])
            assert torch.equal(a.neighbors[lv], b.neighbors[lv])
        assert torch.equal(a.features, b.features) and torch.equal(a.labels, b.labels)
    # The rotated pooling grids are random: another epoch gives other level-1 points.
    ds.set_epoch(5)
    other = batches_of(ds, 0)
    assert not torch.equal(other[0].points[1], alone[0].points[1])


def test_missing_cloud_names_the_keyframe(build, tmp_path):
    ds = KeyframeClouds(build, "test")
    ds.keyframes = [dict(ds.keyframes[0], cloud="clouds/nowhere/000000.ply")]
    with pytest.raises(FileNotFoundError, match=ds.keyframes[0]["id"]):
        ds[0]
