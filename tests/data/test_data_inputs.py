"""The input pipeline: the stage-1 samples hold exactly what the PLYs hold; re-grid and point cap
match plain loops; the draws are pure functions of (seed, epoch, index) or (seed, key), whatever
the worker count; the stage-2 input does not depend on point order."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from cgisnet.data.batch import Collate
from cgisnet.data.clouds import PlaceInputs, SegmentationClouds, sizes_after_regrid
from cgisnet.data.inputs import (
    InputConfig,
    InputPipeline,
    cap_points,
    input_features,
    regrid,
    sample_of,
)
from cgisnet.io.cloud import Cloud, read_cloud_ply
from cgisnet.io.errors import InputError, MissingInputError
from cgisnet.io.labels import BENCHMARK_NYU40_IDS
from cgisnet.io.manifest import Manifest
from cgisnet.models import preset


@pytest.fixture(scope="module")
def manifest(tiny_build):
    return Manifest.read(tiny_build)


def clouds(manifest, split, grid_m=0.04, max_points=None, seed=0, colour=True):
    cfg = InputConfig(max_points=max_points, use_colour=colour, seed=seed)
    pipeline = InputPipeline(cfg, grid_m, manifest.grid_m)
    return SegmentationClouds(manifest, manifest.split_keyframes(split), pipeline)


def test_items_hold_the_stored_cloud_features_and_targets(manifest):
    ds = clouds(manifest, "train")
    assert [kf.id for kf in ds.keyframes] == [
        kf["id"] for kf in manifest.doc["keyframes"] if kf["split"] == "train"
    ]
    for i in range(len(ds)):
        cloud = read_cloud_ply(manifest.cloud_path(ds.keyframes[i]))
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
        assert item.labels.dtype == np.int64 and item.rgb is None
    assert ds.stored_sizes().tolist() == [len(ds[i].xyz) for i in range(len(ds))]
    assert (np.concatenate([ds[i].labels for i in range(len(ds))]) >= 0).any()
    plain = clouds(manifest, "train", colour=False)[0]
    assert plain.features.shape == (len(plain.xyz), 1) and (plain.features == 1).all()
    with pytest.raises(ValueError, match="in_features_dim"):
        input_features(np.zeros((2, 3)), 3)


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


def test_regrid_only_when_coarser_and_matches_a_voxel_loop(manifest):
    stored = clouds(manifest, "val", grid_m=0.04)
    assert not stored.pipeline.regrids  # the stored grid already: nothing to do
    assert not clouds(manifest, "val", grid_m=0.02).pipeline.regrids  # finer: as stored
    coarse = clouds(manifest, "val", grid_m=0.08)
    raw, item = stored[1], coarse[1]
    assert len(item.xyz) < len(raw.xyz)
    want_xyz, want_f, want_l = reference_regrid(raw.xyz, raw.features, raw.labels, 0.08)
    np.testing.assert_allclose(item.xyz, want_xyz, atol=1e-5)
    np.testing.assert_allclose(item.features, want_f, atol=1e-5)
    np.testing.assert_array_equal(item.labels, want_l)
    np.testing.assert_array_equal(regrid(raw, 0.08).xyz, item.xyz)
    assert sizes_after_regrid(coarse).tolist() == [len(coarse[i].xyz) for i in range(len(coarse))]
    # Colours and features are averaged together when both are present, each as alone.
    both = dataclasses.replace(raw, rgb=raw.features[:, 1:] * 255.0)
    both_out = regrid(both, 0.08)
    np.testing.assert_allclose(both_out.rgb / 255.0, item.features[:, 1:], atol=1e-6)
    np.testing.assert_array_equal(both_out.features, item.features)


def test_point_cap_is_a_seeded_subset_per_epoch_and_index(manifest):
    ds = clouds(manifest, "train", max_points=500, seed=3)
    raw = clouds(manifest, "train")[2]
    first = ds[2]
    assert len(first.xyz) == 500
    rows = {tuple(r) for r in raw.xyz.tolist()}
    assert all(tuple(r) in rows for r in first.xyz.tolist())  # a subset of the stored points
    np.testing.assert_array_equal(ds[2].xyz, first.xyz)  # same (seed, epoch, index)
    ds.set_epoch(1)
    assert not np.array_equal(ds[2].xyz, first.xyz)  # a new draw each epoch
    ds.set_epoch(0)
    np.testing.assert_array_equal(ds[2].xyz, first.xyz)
    rng = np.random.default_rng(0)
    assert cap_points(raw, 10**9, rng) is raw
    assert rng.random() == np.random.default_rng(0).random()  # an unused cap draws nothing


def batches_of(ds, num_workers):
    loader = torch.utils.data.DataLoader(
        ds,
        batch_size=3,
        num_workers=num_workers,
        collate_fn=Collate(preset("small").pyramid(random_grid_rotation=True)),
    )
    return list(loader)


def test_batches_do_not_depend_on_worker_count(manifest):
    ds = clouds(manifest, "train", grid_m=0.08, max_points=700, seed=1)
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


def test_missing_cloud_names_the_keyframe(manifest):
    ds = clouds(manifest, "test")
    ds.keyframes = [dataclasses.replace(ds.keyframes[0], cloud="clouds/nowhere/000000.ply")]
    with pytest.raises(MissingInputError, match=ds.keyframes[0].id):
        ds[0]


def test_place_input_is_deterministic_and_order_free(manifest):
    kf = manifest.split_keyframes("val")[0]
    cloud = read_cloud_ply(manifest.cloud_path(kf))
    pipeline = InputPipeline(InputConfig(max_points=len(cloud.xyz) // 2, seed=5), 0.04, 0.04)
    a = pipeline.place_input(cloud, kf.id)
    perm = np.random.default_rng(0).permutation(len(cloud.xyz))
    shuffled = Cloud(cloud.xyz[perm], cloud.rgb[perm], cloud.label[perm])
    b = pipeline.place_input(shuffled, kf.id)
    np.testing.assert_array_equal(a.xyz, b.xyz)
    np.testing.assert_array_equal(a.features, b.features)
    assert len(a.xyz) == len(cloud.xyz) // 2
    other_key = pipeline.place_input(cloud, kf.id + "x")
    assert not np.array_equal(other_key.xyz, a.xyz)  # the subset is drawn from (seed, key)
    np.testing.assert_array_equal(
        pipeline.place_input(cloud).xyz, pipeline.place_input(shuffled).xyz
    )
    items = PlaceInputs([(kf.id, manifest.cloud_path(kf), None)], pipeline)
    np.testing.assert_array_equal(items[0].xyz, a.xyz)
    with pytest.raises(InputError, match="no points"):
        pipeline.place_input(Cloud(cloud.xyz[:0], cloud.rgb[:0], cloud.label[:0]), "empty")


def test_pipeline_round_trips_through_its_record():
    pipeline = InputPipeline(InputConfig(max_points=123, use_colour=False, seed=4), 0.08, 0.04)
    assert InputPipeline.from_dict(pipeline.to_dict()) == pipeline
    assert (
        pipeline.regrids
        and sample_of(
            Cloud(np.zeros((1, 3), np.float32), np.zeros((1, 3), np.uint8), np.zeros(1, np.int32))
        ).labels
        is None
    )


def test_training_draws_vary_and_evaluation_does_not(manifest):
    """Stage 2 (official loader): every training load draws its own point subset and grid
    rotation; draw d is always the same input; the evaluation input is fixed and unrotated."""
    kf = max(manifest.split_keyframes("train"), key=lambda k: k.num_points)
    cloud = read_cloud_ply(manifest.cloud_path(kf))
    pipeline = InputPipeline(InputConfig(max_points=1000), 0.08, manifest.grid_m)  # capped
    collate = Collate(preset("small").pyramid(random_grid_rotation=True))

    def load(draw):
        sample = pipeline.place_input(cloud, kf.id, draw)
        return sample, collate([sample])

    (e1, b_e1), (e2, b_e2) = load(None), load(None)
    (d0, b_d0), (d0b, b_d0b), (d1, b_d1) = load(0), load(0), load(1)
    assert e1.seed is None and d0.seed is not None  # evaluation inputs are never rotated
    np.testing.assert_array_equal(e1.xyz, e2.xyz)
    assert torch.equal(b_e1.points[1], b_e2.points[1])
    np.testing.assert_array_equal(d0.xyz, d0b.xyz)  # a draw is reproducible
    assert torch.equal(b_d0.points[1], b_d0b.points[1])
    assert not np.array_equal(d0.xyz, d1.xyz)  # another draw: other points
    assert not torch.equal(b_d0.points[2], b_d1.points[2])  # and another grid orientation
    alone, together = collate([d0]), collate([d1, d0])  # a cloud's pyramid ignores its batch-mates
    n1 = len(alone.points[1])
    assert torch.equal(alone.points[1], together.points[1][-n1:])
