"""Recall@K against the builder's true matches: plain loops and hand-made rankings."""

from __future__ import annotations

import numpy as np
import pytest

from cgisnet.retrieval.protocol import (
    KeyframeTable,
    evaluate_retrieval,
    exact_search,
    hits_of,
    recall_at_k,
    top_one_percent_k,
)
from cgisnet.scannetpr.ground_truth import is_correct


def test_recall_hand_made_rankings():
    ranked = np.array([[0, 1, 2], [2, 0, 1], [1, 2, -1], [3, 3, 3]])
    matches = [{0}, {1}, {5}, set()]  # q2's true place (5) is absent; q3 has none
    r = recall_at_k(ranked, matches, ks=(1, 2, 3))
    assert r == {1: 0.25, 2: 0.25, 3: 0.5}


def test_recall_negative_one_never_matches_and_k_beyond_width():
    ranked = np.array([[-1, -1], [1, -1]])
    assert recall_at_k(ranked, [{0}, {1}], ks=(1, 2)) == {1: 0.5, 2: 0.5}
    with pytest.raises(ValueError, match="Recall@3"):
        recall_at_k(ranked, [{0}, {1}], ks=(3,))


def test_recall_vs_loop_random():
    rng = np.random.default_rng(2)
    ranked = rng.integers(-1, 30, (200, 10))
    matches = [set(rng.choice(30, rng.integers(0, 4), replace=False).tolist()) for _ in range(200)]
    got = recall_at_k(ranked, matches, ks=(1, 3, 10))
    for k in (1, 3, 10):
        want = (
            sum(
                any(d in m for d in row[:k] if d >= 0)
                for row, m in zip(ranked, matches, strict=True)
            )
            / 200
        )
        assert got[k] == pytest.approx(want)


def test_exact_search_ties_lower_index_first_and_padding():
    xb = np.array([[1, 0], [0, 1], [1, 0], [0, 1], [1, 0]], np.float32)
    d, i = exact_search(np.array([[1, 0], [0.5, 0.5]], np.float32), xb, 7)
    assert i[0].tolist() == [0, 2, 4, 1, 3, -1, -1]
    assert i[1].tolist() == [0, 1, 2, 3, 4, -1, -1]  # all equidistant: index order
    assert np.isinf(d[:, 5:]).all()
    assert d[0, :3] == pytest.approx([0, 0, 0])
    _, i2 = exact_search(np.array([[1, 0]], np.float32), xb, 2)  # a tie cut by k keeps the lowest
    assert i2[0].tolist() == [0, 2]


def test_top_one_percent_k():
    assert top_one_percent_k(99) is None
    assert top_one_percent_k(100) == 1
    assert top_one_percent_k(236) == 2
    assert top_one_percent_k(3000) == 30


def hand_made():
    e = np.eye(4, dtype=np.float32)
    xb = e[:3]
    db = [
        {"id": "A/0", "scan": "A", "centroid_world": [0, 0, 0]},
        {"id": "A/9", "scan": "A", "centroid_world": [5, 0, 0]},
        {"id": "B/0", "scan": "B", "centroid_world": [0, 0, 0]},
    ]
    xq = np.stack([e[0], e[2], 0.8 * e[2] + 0.6 * e[0], e[1]]).astype(np.float32)
    q = [
        {"id": "A/1", "scan": "A", "centroid_world": [1, 0, 0]},
        {"id": "A/5", "scan": "A", "centroid_world": [4, 0, 0]},
        {"id": "B/3", "scan": "B", "centroid_world": [2.5, 0, 0]},
        {"id": "B/5", "scan": "B", "centroid_world": [3.5, 0, 0]},
    ]
    qt, dt = KeyframeTable.from_meta(q), KeyframeTable.from_meta(db)
    correct = is_correct(qt.scans, qt.centroids_world, dt.scans, dt.centroids_world, 3.0)
    return xq, xb, qt, dt, [np.flatnonzero(row) for row in correct]


def test_evaluate_retrieval_hand_checked():
    xq, xb, q, db, matches = hand_made()
    r = evaluate_retrieval(xq, xb, q, db, matches, ks=(1, 2, 3, 5), store_k=3)
    # q0 → A/0 (1 m) ✓; q1 → B/0 ✗, then the tie A/0 (4 m ✗) before A/9 (1 m ✓ at rank 3);
    # q2 → B/0 (2.5 m) ✓; q3 → A/9 ✗, A/0 ✗, B/0 (3.5 m ✗): no true match at all.
    assert r["recall_at_k"] == {"1": 0.5, "2": 0.5, "3": 0.75, "5": 0.75}
    assert r["counts"] == {"database": 3, "queries": 4, "unanswerable_queries": 1, "success_m": 3.0}
    assert r["per_scene"]["A"]["recall_at_k"] == {"1": 0.5, "2": 0.5, "3": 1.0, "5": 1.0}
    assert r["per_scene"]["B"]["recall_at_k"] == {"1": 0.5, "2": 0.5, "3": 0.5, "5": 0.5}
    assert r["per_scene"]["A"]["database"] == 2
    t = r["top1"]
    assert t["same_scan_fraction"] == 0.5
    assert t["success_centroid_m"] == {"count": 2, "mean": 1.75, "median": 1.75, "max": 2.5}
    assert t["descriptor_l2_success"]["mean"] == pytest.approx(np.sqrt(0.4) / 2, abs=1e-6)
    assert r["recall_at_top_1_percent"] is None
    q1 = r["queries"][1]
    assert q1["retrieved"] == ["B/0", "A/0", "A/9"]
    assert q1["success"] == [False, False, True]
    assert q1["first_correct_rank"] == 3
    assert q1["centroid_m"] == [None, 4.0, 1.0]
    assert r["queries"][3]["first_correct_rank"] is None
    assert r["queries"][3]["answerable"] is False


def test_evaluate_retrieval_custom_search_and_hits():
    xq, xb, q, db, matches = hand_made()
    calls = []

    def search(x, k):
        calls.append(k)
        return exact_search(x, xb, k)

    r = evaluate_retrieval(xq, xb, q, db, matches, ks=(1, 25), search=search)
    assert calls == [25] and r["recall_at_k"]["25"] == 0.75  # 25 > database: whole database
    hits = hits_of(np.array([[0], [-1], [2], [2]]), matches)
    assert hits[:, 0].tolist() == [True, False, True, False]
