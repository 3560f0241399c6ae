"""The builder's ground truth: the greedy database and the one "correct retrieval" rule, against
plain loops (evaluation reads what these decide from eval/<split>.json)."""

from __future__ import annotations

import numpy as np

from cgisnet.scannetpr.ground_truth import greedy_database, is_correct


def plain_greedy(scans, centroids, radius):
    chosen = []
    for k in range(len(scans)):
        ok = True
        for j in chosen:
            if scans[j] == scans[k]:
                d = sum((centroids[k][a] - centroids[j][a]) ** 2 for a in range(3)) ** 0.5
                if d < radius:
                    ok = False
        if ok:
            chosen.append(k)
    return chosen


def random_walks(rng, n=400, scans=5):
    scan_ids = [f"scene{s // 2:04d}_{s % 2:02d}" for s in rng.integers(0, scans, n)]
    centroids = np.cumsum(rng.normal(0, 0.7, (n, 3)), axis=0)
    return scan_ids, centroids


def test_greedy_database_matches_plain_loop_per_scan():
    rng = np.random.default_rng(0)
    scans, cent = random_walks(rng)
    got = greedy_database(scans, cent, 3.0)
    assert got.tolist() == plain_greedy(scans, cent.tolist(), 3.0)
    for s in sorted(set(scans)):  # one scan alone picks the same entries
        rows = np.flatnonzero(np.array(scans) == s)
        alone = greedy_database([s] * len(rows), cent[rows], 3.0)
        assert rows[alone].tolist() == [g for g in got if scans[g] == s]


def test_greedy_boundary_is_inclusive_at_radius():
    cent = np.array([[0, 0, 0], [3.0, 0, 0], [2.999, 0, 0], [0, 0, 0]], float)
    assert greedy_database(["a", "a", "a", "b"], cent, 3.0).tolist() == [0, 1, 3]


def test_correct_retrieval_rule_vs_loop():
    rng = np.random.default_rng(1)
    scans, cent = random_walks(rng, 300)
    db = greedy_database(scans, cent, 3.0)
    q = np.setdiff1d(np.arange(len(scans)), db)
    got = is_correct([scans[i] for i in q], cent[q], [scans[j] for j in db], cent[db], 3.0)
    for row, i in zip(got, q, strict=True):
        want = [scans[j] == scans[i] and np.linalg.norm(cent[j] - cent[i]) < 3.0 for j in db]
        assert row.tolist() == want
        assert any(want), "the greedy 3 m rule leaves every query a true match"
    boundary = is_correct(["a", "a"], np.zeros((2, 3)), ["a", "b"], [[3.0, 0, 0], [0, 0, 0]], 3.0)
    assert not boundary.any()  # strictly closer than 3 m, same scan only
