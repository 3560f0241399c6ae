"""Evaluation ground truth (docs/paper.md F.1): the greedy per-scan database, the queries, true matches.

Per scan, in keyframe order: the first keyframe joins the database; a later one joins iff its world
centroid is >= `database_m` from every database entry of the same scan. Every other keyframe is a
query. `is_correct` is the one rule of a correct retrieval (same scan, world centroids closer than
`success_m`): the builder applies it once and writes each query's true matches into
`eval/<split>.json`; evaluation reads them from there and never re-derives the rule.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from cgisnet.io.artifacts import EVAL_FORMAT
from cgisnet.io.layout import keyframe_id
from cgisnet.scannetpr.tuples import ScanKeyframes, pairwise_distances


def is_correct(
    query_scans: Sequence[str],
    query_centroids: np.ndarray,
    db_scans: Sequence[str],
    db_centroids: np.ndarray,
    success_m: float,
) -> np.ndarray:
    """(Q, D) bool: database entry d is a correct retrieval for query q (same scan, world
    centroids strictly closer than `success_m`)."""
    same_scan = np.asarray(query_scans, object)[:, None] == np.asarray(db_scans, object)[None, :]
    return same_scan & (pairwise_distances(query_centroids, db_centroids) < success_m)


def greedy_database(
    scan_ids: Sequence[str], centroids_world: np.ndarray, database_m: float
) -> np.ndarray:
    """Indices (input order) of the database keyframes chosen by the greedy per-scan rule."""
    scans = np.asarray(scan_ids, dtype=object)
    c = np.asarray(centroids_world, np.float64).reshape(len(scans), 3)
    chosen: dict[str, list[int]] = {}
    picked: list[int] = []
    for k in range(len(scans)):  # sequential by definition: each decision depends on earlier ones
        members = chosen.setdefault(scans[k], [])
        if not members or np.linalg.norm(c[members] - c[k], axis=1).min() >= database_m:
            members.append(k)
            picked.append(k)
    return np.asarray(picked, np.int64)


def ground_truth_document(
    split: str, scans: list[ScanKeyframes], database_m: float, success_m: float
) -> dict:
    """The `eval/<split>.json` artifact."""
    database: list[str] = []
    queries: list[dict] = []
    for s in scans:
        ids = [keyframe_id(s.scan, f) for f in s.frames]
        db = greedy_database([s.scan] * len(ids), s.centroids_world, database_m)
        database += [ids[k] for k in db]
        is_db = np.zeros(len(ids), bool)
        is_db[db] = True
        query = np.flatnonzero(~is_db)
        scan_of = [s.scan] * len(ids)
        correct = is_correct(
            [scan_of[k] for k in query],
            s.centroids_world[query],
            [scan_of[k] for k in db],
            s.centroids_world[db],
            success_m,
        )
        for k, row in zip(query, correct, strict=True):
            queries.append({"id": ids[k], "matches": [ids[db[j]] for j in np.flatnonzero(row)]})
    return {
        "format": EVAL_FORMAT,
        "split": split,
        "database_m": database_m,
        "success_m": success_m,
        "database": database,
        "queries": queries,
    }
