"""Positives/negatives and the evaluation database against plain loops."""

from __future__ import annotations

import math

import numpy as np

from cgisnet.scannetpr.ground_truth import greedy_database, ground_truth_document
from cgisnet.scannetpr.tuples import ScanKeyframes, positives_negatives, tuples_document


def _scan(rng, name, n):
    c = np.cumsum(rng.normal(0, 0.8, (n, 3)), axis=0)
    return ScanKeyframes(name, name[:-3], [15 * k for k in range(n)], c)


def test_positives_negatives_match_loops():
    rng = np.random.default_rng(0)
    s = _scan(rng, "scene0001_00", 40)
    pos, neg = positives_negatives(s.centroids_world, 2.0, 4.0)
    for j in range(40):
        d = [math.dist(s.centroids_world[j], s.centroids_world[k]) for k in range(40)]
        assert pos[j] == [k for k in range(40) if k != j and d[k] < 2.0]
        assert neg[j] == [k for k in range(40) if d[k] > 4.0]
        assert j not in pos[j] and not set(pos[j]) & set(neg[j])
    assert sum(map(len, pos)) > 0 and sum(map(len, neg)) > 0
    doc = tuples_document("train", [s], 2.0, 4.0)
    assert doc["scans"]["scene0001_00"]["positives"] == pos
    assert doc["scans"]["scene0001_00"]["scene"] == "scene0001"


def test_greedy_database_and_queries_match_loops():
    rng = np.random.default_rng(1)
    scans = [_scan(rng, f"scene000{i}_00", 30) for i in range(3)]
    doc = ground_truth_document("test", scans, 3.0, 3.0)
    db_ids, query_ids = set(doc["database"]), {q["id"] for q in doc["queries"]}
    for s in scans:
        db = []
        for k, c in enumerate(s.centroids_world):
            if all(math.dist(c, s.centroids_world[j]) >= 3.0 for j in db):
                db.append(k)
        assert greedy_database([s.scan] * len(s.frames), s.centroids_world, 3.0).tolist() == db
        assert db[0] == 0
        for k, f in enumerate(s.frames):
            kid = f"{s.scan}/{f}"
            assert (kid in db_ids) == (k in db) and (kid in query_ids) == (k not in db)
    matches = {q["id"]: q["matches"] for q in doc["queries"]}
    for s in scans:
        index = {f"{s.scan}/{f}": k for k, f in enumerate(s.frames)}
        for qid, m in matches.items():
            if not qid.startswith(s.scan):
                continue
            q = s.centroids_world[index[qid]]
            want = [
                d
                for d in doc["database"]
                if d.startswith(s.scan + "/") and math.dist(q, s.centroids_world[index[d]]) < 3.0
            ]
            assert m == want and m  # every query has an answer by construction
