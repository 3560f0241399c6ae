"""Evaluation ground truth (SPEC F.1): the greedy per-scan database, the queries, true matches.

Per scan, in keyframe order: the first keyframe joins the database; a later one joins iff its world
centroid is >= `database_m` from every database entry of the same scan. Every other keyframe is a
query; its true matches are the database entries of the same scan closer than `success_m`.
Keyframes are named `<scan>/<frame>`.
"""

from __future__ import annotations

import numpy as np

from cgisnet.build.tuples import ScanKeyframes, pairwise_distances
from cgisnet.retrieval import protocol


def keyframe_id(scan: str, frame: int) -> str:
    """The name of a keyframe everywhere in the build's artifacts."""
    return f"{scan}/{frame}"


def greedy_database(centroids_world: np.ndarray, database_m: float) -> list[int]:
    """Indices (keyframe order) of the database entries of one scan (the protocol's greedy rule)."""
    c = np.asarray(centroids_world, np.float64).reshape(-1, 3)
    return protocol.greedy_database(["scan"] * len(c), c, database_m).tolist()


def ground_truth_document(
    split: str, scans: list[ScanKeyframes], database_m: float, success_m: float
) -> dict:
    """The `eval/<split>.json` artifact."""
    database: list[str] = []
    queries: list[dict] = []
    for s in scans:
        db = greedy_database(s.centroids_world, database_m)
        database += [keyframe_id(s.scan, s.frames[k]) for k in db]
        is_db = np.zeros(len(s.frames), bool)
        is_db[db] = True
        d = pairwise_distances(s.centroids_world, s.centroids_world[db])
        for k in np.flatnonzero(~is_db):
            close = np.flatnonzero(d[k] < success_m)
            queries.append(
                {
                    "id": keyframe_id(s.scan, s.frames[k]),
                    "matches": [keyframe_id(s.scan, s.frames[db[j]]) for j in close],
                }
            )
    return {
        "format": "cgisnet.build.eval/1",
        "split": split,
        "database_m": database_m,
        "success_m": success_m,
        "database": database,
        "queries": queries,
    }
