"""PlaceDatabase: exact and approximate search, ties, incremental add, save/load round trip."""

from __future__ import annotations

import numpy as np
import pytest

from cgisnet.retrieval.database import PlaceDatabase
from cgisnet.retrieval.protocol import exact_search


def unit(rng, n, d=32):
    x = rng.normal(size=(n, d)).astype(np.float32)
    return x / np.linalg.norm(x, axis=1, keepdims=True)


@pytest.mark.parametrize("nq", [3, 64])  # faiss switches to BLAS from 20 queries on
def test_flat_equals_exact_search_with_plain_l2(nq):
    rng = np.random.default_rng(0)
    xb, xq = unit(rng, 500), unit(rng, nq)
    db = PlaceDatabase.build(xb)
    d, i = db.search(xq, 10)
    d_ref, i_ref = exact_search(xq, xb, 10)
    assert (i == i_ref).all()
    assert np.allclose(d, d_ref, atol=1e-5)  # non-squared L2
    brute = np.linalg.norm(xq[:, None].astype(np.float64) - xb[None], axis=2)
    assert np.allclose(d[:, 0], brute.min(1), atol=1e-5)


@pytest.mark.parametrize("nq", [1, 30])
def test_ties_rank_lower_index_first(nq):
    xb = np.tile(np.eye(4, dtype=np.float32)[[0, 1]], (4, 1))  # entries 0,2,4,6 equal; 1,3,5,7
    db = PlaceDatabase.build(xb)
    xq = np.repeat(np.eye(4, dtype=np.float32)[[0]], nq, axis=0)
    _, i = db.search(xq, 6)
    assert (i == [0, 2, 4, 6, 1, 3]).all()
    _, i = db.search(xq, 2)  # the tie cut by k keeps the lowest indices
    assert (i == [0, 2]).all()
    _, i_ref = exact_search(xq, xb, 6)
    assert (i_ref == [0, 2, 4, 6, 1, 3]).all()


def test_k_larger_than_database_pads():
    db = PlaceDatabase.build(np.eye(3, dtype=np.float32))
    d, i = db.search(np.eye(3, dtype=np.float32)[:1], 5)
    assert i[0].tolist() == [0, 1, 2, -1, -1]
    assert np.isinf(d[0, 3:]).all() and d[0, 0] == 0.0


def test_incremental_add_equals_build_and_metadata():
    rng = np.random.default_rng(1)
    xb = unit(rng, 300)
    meta = [{"id": f"s/{k}", "centroid_world": np.array([k, 0.0, 0.0])} for k in range(300)]
    whole = PlaceDatabase.build(xb, meta)
    parts = PlaceDatabase(32)
    parts.add(xb[:100], meta[:100])
    parts.add(
        xb[100:], {"id": [m["id"] for m in meta[100:]], "centroid_world": np.arange(100, 300)}
    )
    xq = unit(rng, 20)
    assert (whole.search(xq, 5)[1] == parts.search(xq, 5)[1]).all()
    assert len(parts) == 300 and parts.metadata(150)["id"] == "s/150"
    assert whole.metadata(7)["centroid_world"] == [7.0, 0.0, 0.0]
    with pytest.raises(IndexError):
        whole.metadata(300)
    with pytest.raises(ValueError, match="metadata"):
        parts.add(xb[:2], [{}])
    with pytest.raises(ValueError, match="shape"):
        parts.add(unit(rng, 2, 16))


def test_ivfpq_trains_searches_and_round_trips(tmp_path):
    rng = np.random.default_rng(2)
    centres = unit(rng, 40, 64)
    xb = centres[rng.integers(0, 40, 2000)] + 0.05 * rng.normal(size=(2000, 64)).astype(np.float32)
    db = PlaceDatabase(64, "IVF16,PQ16")
    assert not db.is_trained
    db.add(xb, [{"n": k} for k in range(2000)])
    assert db.is_trained
    db.set_search_parameters("nprobe=4")
    xq = xb[:50] + 0.01 * rng.normal(size=(50, 64)).astype(np.float32)
    d, i = db.search(xq, 1)
    assert (i[:, 0] == np.arange(50)).mean() > 0.5  # PQ is lossy but finds most own points
    assert (np.diff(db.search(xq, 5)[0], axis=1) >= 0).all()
    db.save(tmp_path / "db")
    back = PlaceDatabase.load(tmp_path / "db")
    assert back.factory == "IVF16,PQ16" and back.search_parameters == "nprobe=4"
    d2, i2 = back.search(xq, 1)
    assert (i2 == i).all() and np.allclose(d2, d)
    assert back.metadata(1999) == {"n": 1999}


def test_untrainable_factory_is_a_clear_error():
    with pytest.raises(ValueError, match="cannot be trained on 10 vectors"):
        PlaceDatabase.build(np.eye(10, 16, dtype=np.float32), factory="IVF64,Flat")
    with pytest.raises(ValueError, match="factory"):
        PlaceDatabase(16, "NotAnIndex")
    with pytest.raises(ValueError, match="metric"):
        PlaceDatabase(16, metric="cosine")


def test_hnsw_and_inner_product():
    rng = np.random.default_rng(3)
    xb, xq = unit(rng, 400), unit(rng, 10)
    d, i = PlaceDatabase.build(xb, factory="HNSW16").search(xq, 3)
    assert (i[:, 0] == exact_search(xq, xb, 1)[1][:, 0]).mean() >= 0.8
    d, i = PlaceDatabase.build(xb, metric="ip").search(xq, 3)
    ip = xq @ xb.T
    assert (i[:, 0] == ip.argmax(1)).all()
    assert np.allclose(d[:, 0], ip.max(1), atol=1e-5)
    assert (np.diff(d, axis=1) <= 0).all()  # inner products descending


def test_flat_save_load_round_trip(tmp_path):
    rng = np.random.default_rng(4)
    xb = unit(rng, 200)
    meta = [{"id": f"scan/{k}", "cloud": f"clouds/{k}.ply"} for k in range(200)]
    db = PlaceDatabase.build(xb, meta)
    db.save(tmp_path / "db")
    db.add(xb[:5], meta[:5])
    db.save(tmp_path / "db")  # replaces the earlier one
    back = PlaceDatabase.load(tmp_path / "db")
    assert len(back) == 205 and back.metric == "l2" and back.dim == 32
    xq = unit(rng, 7)
    assert (back.search(xq, 4)[1] == db.search(xq, 4)[1]).all()
    assert back.metadata(201) == meta[1]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["db"]  # no temp folders left
