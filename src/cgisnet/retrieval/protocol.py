"""Recall@K of rankings against the builder's ground truth (docs/paper.md F, choice 6), in numpy.

Which keyframes form the database and which database entries are correct for a query is decided
once, by the builder (`cgisnet.scannetpr.ground_truth`: greedy 3 m database, same scan and < 3 m),
and read from `eval/<split>.json`; here a retrieval is correct iff it is one of the query's true
matches. Recall@K = fraction of queries with a correct retrieval in the top K.

Rankings are (Q, k) arrays of database indices, best first, -1 where no entry was returned (a
database smaller than k); -1 never counts as correct. If K exceeds the database size, Recall@K is
over the whole database (every entry ranked). Equal descriptor distances rank the lower database
index first (as faiss's exact index does), so results are deterministic.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

DEFAULT_KS = (1, 2, 3, 5, 10, 25)


@dataclass(frozen=True)
class KeyframeTable:
    """Keyframe metadata as columns (what the protocol needs of each keyframe)."""

    ids: list[str]
    """Keyframe names (`<scan>/<frame>` in the builder's artifacts)."""
    scans: np.ndarray
    """(n,) scan id strings."""
    scenes: np.ndarray
    """(n,) scene id strings (the scan id when not given)."""
    centroids_world: np.ndarray
    """(n, 3) float64 world-frame centroids, metres."""

    def __len__(self) -> int:
        return len(self.ids)

    @classmethod
    def from_meta(cls, meta: Sequence[Mapping] | Mapping[str, Sequence]) -> KeyframeTable:
        """From a list of dicts or columns with keys id, scan, centroid_world (scene optional)."""
        if isinstance(meta, Mapping):
            cols = meta
            n = len(cols["scan"])
        else:
            n = len(meta)
            cols = {key: [m.get(key) for m in meta] for key in ("id", "scan", "scene")}
            cols["centroid_world"] = [m["centroid_world"] for m in meta] if n else []
        scans = np.array([str(s) for s in cols["scan"]], dtype=object)
        scene_col = cols.get("scene")
        scenes = np.array(
            [
                str(s if s is not None else c)
                for s, c in zip(scene_col or [None] * n, scans, strict=True)
            ],
            dtype=object,
        )
        id_col = cols.get("id")
        ids = [str(i if i is not None else k) for k, i in enumerate(id_col or [None] * n)]
        centroids = np.asarray(cols["centroid_world"], np.float64).reshape(n, 3)
        return cls(ids=ids, scans=scans, scenes=scenes, centroids_world=centroids)

    @classmethod
    def from_keyframes(cls, keyframes: Sequence) -> KeyframeTable:
        """From manifest keyframes (`cgisnet.io.artifacts.Keyframe`)."""
        return cls(
            ids=[kf.id for kf in keyframes],
            scans=np.array([kf.scan for kf in keyframes], dtype=object),
            scenes=np.array([kf.scene for kf in keyframes], dtype=object),
            centroids_world=np.array([kf.centroid_world for kf in keyframes], np.float64).reshape(
                -1, 3
            ),
        )

    def subset(self, index: np.ndarray) -> KeyframeTable:
        index = np.asarray(index, np.int64)
        return KeyframeTable(
            ids=[self.ids[i] for i in index],
            scans=self.scans[index],
            scenes=self.scenes[index],
            centroids_world=self.centroids_world[index],
        )


def hits_of(ranked: np.ndarray, matches: Sequence[Sequence[int]]) -> np.ndarray:
    """(Q, k) bool: ranked[q, j] is one of query q's true matches (database indices; -1 never)."""
    ranked = np.asarray(ranked, np.int64)
    if ranked.ndim != 2:
        raise ValueError(f"rankings must be (Q, k), got shape {ranked.shape}")
    if len(matches) != len(ranked):
        raise ValueError(f"{len(ranked)} rankings but {len(matches)} match sets")
    # Vectorised membership: encode (query, db id) pairs as one integer each.
    width = int(max(ranked.max(initial=0), max((max(m, default=0) for m in matches), default=0)))
    width += 1
    sizes = [len(m) for m in matches]
    flat = np.fromiter((int(d) for m in matches for d in m), np.int64, sum(sizes))
    keys = np.repeat(np.arange(len(matches), dtype=np.int64), sizes) * width + flat
    ranked_keys = np.arange(len(ranked), dtype=np.int64)[:, None] * width + ranked
    return (ranked >= 0) & np.isin(ranked_keys, keys)


def recall_from_hits(hits: np.ndarray, ks: Sequence[int]) -> dict[int, float]:
    """Recall@K from a (Q, k) bool matrix of correct retrievals (columns = ranks)."""
    hits = np.asarray(hits, bool)
    if hits.ndim != 2:
        raise ValueError(f"hits must be (Q, k), got shape {hits.shape}")
    out = {}
    for k in ks:
        if not 1 <= k <= hits.shape[1]:
            raise ValueError(
                f"Recall@{k} needs a ranking of >= {k} columns, got {hits.shape[1]} "
                "(pad with -1 where the database has fewer entries)"
            )
        out[int(k)] = float(hits[:, :k].any(axis=1).mean()) if len(hits) else 0.0
    return out


def recall_at_k(
    ranked_db_ids: np.ndarray, matches: Sequence[Sequence[int]], ks: Sequence[int] = DEFAULT_KS
) -> dict[int, float]:
    """Recall@K of a (Q, k) ranking of database ids (-1 = none) given each query's true matches."""
    return recall_from_hits(hits_of(ranked_db_ids, matches), ks)


def top_one_percent_k(database_size: int) -> int | None:
    """K of "top 1 %" recall (PointNetVLAD's definition), or None under 100 database entries."""
    if database_size < 100:
        return None
    return max(1, round(database_size / 100.0))


def exact_search(xq: np.ndarray, xb: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Exact L2 (D, I), float64, ties to the lower index, -1 / inf past the database size."""
    xq = np.asarray(xq, np.float64)
    xb = np.asarray(xb, np.float64)
    q, n = len(xq), len(xb)
    dist = np.full((q, k), np.inf)
    ids = np.full((q, k), -1, np.int64)
    kk = min(k, n)
    for start in range(0, q, 1024):  # chunks bound the (chunk, N) distance matrix
        block = xq[start : start + 1024]
        d2 = (block**2).sum(1)[:, None] + (xb**2).sum(1)[None] - 2.0 * block @ xb.T
        order = np.argsort(d2, axis=1, kind="stable")[:, :kk]
        ids[start : start + len(block), :kk] = order
        dist[start : start + len(block), :kk] = np.sqrt(
            np.maximum(np.take_along_axis(d2, order, 1), 0.0)
        )
    return dist, ids


def _stats(values: np.ndarray) -> dict:
    values = np.asarray(values, np.float64)
    if len(values) == 0:
        return {"count": 0, "mean": None, "median": None, "max": None}
    return {
        "count": len(values),
        "mean": float(values.mean()),
        "median": float(np.median(values)),
        "max": float(values.max()),
    }


def evaluate_retrieval(
    xq: np.ndarray,
    xb: np.ndarray,
    query: KeyframeTable,
    database: KeyframeTable,
    matches: Sequence[Sequence[int]],
    ks: Sequence[int] = DEFAULT_KS,
    success_m: float = 3.0,
    search: Callable[[np.ndarray, int], tuple[np.ndarray, np.ndarray]] | None = None,
    store_k: int = 10,
) -> dict:
    """Recall@K, per-scene recall, top-1 statistics and per-query rankings of one evaluation.

    `matches[q]` are the database indices that count as correct for query q (the builder's
    ground truth; `success_m` is recorded with it). `search(xq, k) -> (D, I)` ranks the database
    (default: `exact_search` over `xb`; e.g. pass `PlaceDatabase.search` to use a faiss index).
    Returns plain numbers and lists (see `results.py` for the layout); the only
    non-deterministic value is `search_seconds`.
    """
    if len(xq) != len(query) or len(xb) != len(database):
        raise ValueError(
            f"{len(xq)} query / {len(xb)} database descriptors for "
            f"{len(query)} / {len(database)} metadata records"
        )
    ks = sorted({int(k) for k in ks})
    n = len(database)
    if n == 0:
        raise ValueError("the database is empty: nothing to evaluate against")
    k1p = top_one_percent_k(n)
    k_search = max([*ks, store_k, k1p or 1])
    search = search or (lambda x, k: exact_search(x, xb, k))
    start = time.perf_counter()
    dist, ranked = search(np.asarray(xq, np.float32), k_search)
    search_seconds = time.perf_counter() - start
    ranked = np.asarray(ranked, np.int64)
    hits = hits_of(ranked, matches)
    recall = recall_from_hits(hits, ks)
    answerable = np.array([len(m) > 0 for m in matches], bool)

    return {
        "counts": {
            "database": n,
            "queries": len(query),
            "unanswerable_queries": int((~answerable).sum()),
            "success_m": float(success_m),
        },
        "recall_at_k": {str(k): v for k, v in recall.items()},
        "recall_at_top_1_percent": (
            {"k": k1p, "recall": recall_from_hits(hits, [k1p])[k1p]} if k1p else None
        ),
        "per_scene": _per_scene(query, database, hits, ks),
        "top1": _top1(query, database, ranked, dist, hits),
        "queries": _query_records(query, database, ranked, dist, hits, answerable, store_k),
        "search_seconds": search_seconds,
    }


def _per_scene(query: KeyframeTable, database: KeyframeTable, hits, ks) -> dict:
    out = {}
    for scene in sorted(set(query.scenes.tolist())):
        rows = query.scenes == scene
        out[scene] = {
            "queries": int(rows.sum()),
            "database": int((database.scenes == scene).sum()),
            "recall_at_k": {str(k): v for k, v in recall_from_hits(hits[rows], ks).items()},
        }
    return out


def _top1(query: KeyframeTable, database: KeyframeTable, ranked, dist, hits) -> dict:
    """How far the top-1 place is, and how close in descriptor space, split by success."""
    top1 = ranked[:, 0] if len(ranked) else np.zeros(0, np.int64)
    has_top1 = top1 >= 0
    safe = np.where(has_top1, top1, 0)
    same_scan = has_top1 & (database.scans[safe] == query.scans)
    centroid_m = np.linalg.norm(database.centroids_world[safe] - query.centroids_world, axis=1)
    success1 = hits[:, 0] if len(hits) else np.zeros(0, bool)
    d1 = np.asarray(dist, np.float64)[:, 0] if len(dist) else np.zeros(0)
    return {
        "same_scan_fraction": float(same_scan.mean()) if len(query) else 0.0,
        "success_centroid_m": _stats(centroid_m[success1]),
        "same_scan_centroid_m": _stats(centroid_m[same_scan]),
        "descriptor_l2_success": _stats(d1[success1]),
        "descriptor_l2_failure": _stats(d1[has_top1 & ~success1]),
    }


def _query_records(query, database, ranked, dist, hits, answerable, store_k) -> list[dict]:
    """One record per query: its first `store_k` places, distances, successes."""
    width = min(store_k, ranked.shape[1])
    r_all = ranked[:, :width]
    keep_all = r_all >= 0
    r_safe = np.where(keep_all, r_all, 0)
    same_all = keep_all & (database.scans[r_safe] == query.scans[:, None])
    cm_all = np.linalg.norm(
        database.centroids_world[r_safe] - query.centroids_world[:, None], axis=2
    )
    first = np.where(hits.any(axis=1), hits.argmax(axis=1) + 1, 0)
    dist_all = np.asarray(dist, np.float64)[:, :width]
    records = []
    for q in range(len(query)):  # one record per query: the output itself is per query
        keep = keep_all[q]
        records.append(
            {
                "id": query.ids[q],
                "retrieved": [database.ids[i] for i in r_all[q][keep]],
                "descriptor_l2": dist_all[q][keep].tolist(),
                "centroid_m": [
                    float(c) if s else None
                    for c, s in zip(cm_all[q][keep], same_all[q][keep], strict=True)
                ],
                "success": hits[q, :width][keep].tolist(),
                "first_correct_rank": int(first[q]) or None,
                "answerable": bool(answerable[q]),
            }
        )
    return records
