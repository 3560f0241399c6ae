"""`PlaceRecognizer`: describe clouds and rank a saved database's places."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cgisnet.io.cloud import read_cloud_ply
from cgisnet.io.manifest import Manifest
from cgisnet.methods.histogram import HistogramDescriptor
from cgisnet.methods.random import RandomConfig, RandomDescriptor
from cgisnet.query.recognizer import Match, PlaceRecognizer
from cgisnet.retrieval.database import PlaceDatabase
from cgisnet.retrieval.describe import describe_keyframes
from cgisnet.retrieval.extract import database_records


@pytest.fixture(scope="module")
def world_db(tiny_build, tmp_path_factory):
    """A histogram database of every val keyframe, saved; returns (build split, folder)."""
    out = tmp_path_factory.mktemp("recognizer")
    manifest = Manifest.read(tiny_build)
    keyframes = manifest.require_split("val")
    x, _ = describe_keyframes(HistogramDescriptor(), manifest, keyframes, progress=False)
    db = PlaceDatabase.build(x, database_records(manifest, keyframes, "histogram"))
    db.save(out / "db")
    return (manifest, keyframes), out / "db"


def test_own_cloud_is_rank_one_at_distance_zero(world_db):
    (manifest, keyframes), folder = world_db
    rec = PlaceRecognizer.from_paths("histogram", folder)
    kfs = keyframes[2:5]
    clouds = [read_cloud_ply(manifest.cloud_path(kf)) for kf in kfs]
    results = rec.query(clouds, k=3)
    assert len(results) == 3
    for kf, matches in zip(kfs, results, strict=True):
        assert [m.rank for m in matches] == [1, 2, 3]
        assert all(isinstance(m, Match) for m in matches)
        assert matches[0].metadata["key"] == kf.id and matches[0].distance < 1e-3
        assert [m.distance for m in matches] == sorted(m.distance for m in matches)
        meta = matches[0].metadata
        assert meta["scan"] == kf.scan and meta["frame"] == kf.frame
        assert np.allclose(meta["centroid_world"], kf.centroid_world)
        assert Path(meta["cloud"]).is_file()
    np.testing.assert_array_equal(rec.describe(clouds), HistogramDescriptor().describe(clouds))


def test_k_beyond_the_database_and_descriptor_queries(world_db):
    _, folder = world_db
    rec = PlaceRecognizer.from_paths("histogram", folder)
    n = len(rec.database)
    xq = np.eye(1, rec.describer.dim, dtype=np.float32)
    (matches,) = rec.query_descriptors(xq, k=n + 5)
    assert len(matches) == n and sorted(m.index for m in matches) == list(range(n))


def test_incompatible_describers_and_missing_folder(world_db, tmp_path):
    _, folder = world_db
    db = PlaceDatabase.load(folder)
    with pytest.raises(ValueError, match="656-d descriptors but 'random' makes 256-d"):
        PlaceRecognizer(RandomDescriptor(), db)
    same_dim = RandomDescriptor(RandomConfig(dim=db.dim))
    with pytest.raises(ValueError, match="made with method 'histogram', not 'random'"):
        PlaceRecognizer(same_dim, db)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        PlaceRecognizer.from_paths("histogram", tmp_path / "nowhere")


def test_random_recognizer_with_keys(world_db, tmp_path):
    """A random-descriptor map answers a keyframe's key with that keyframe (seeded by key)."""
    (manifest, keyframes), _ = world_db
    d = RandomDescriptor()
    keys = [kf.id for kf in keyframes]
    clouds = [read_cloud_ply(manifest.cloud_path(kf)) for kf in keyframes]
    PlaceDatabase.build(
        d.describe(clouds, keys), database_records(manifest, keyframes, "random")
    ).save(tmp_path / "r")
    rec = PlaceRecognizer.from_paths("random", tmp_path / "r")
    (matches,) = rec.query(clouds[:1], k=1, keys=keys[:1])
    assert matches[0].metadata["key"] == keys[0] and matches[0].distance < 1e-3
    with pytest.raises(ValueError, match="needs a key"):
        rec.query(clouds[:1], k=1)
    assert manifest.ground_truth("val").split == "val"
