"""From descriptors of a split's keyframes to `results.json` (the numbers of `cgisnet evaluate`).

The caller (the evaluate command) computes one descriptor per keyframe and times it; this module
applies the protocol: the greedy 3 m database (or the builder's list of database ids), a
`PlaceDatabase` over it, every other keyframe as a query, and `protocol.evaluate_retrieval`.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cgisnet.retrieval.database import PlaceDatabase
from cgisnet.retrieval.protocol import (
    DEFAULT_KS,
    KeyframeTable,
    evaluate_retrieval,
    split_database_queries,
)
from cgisnet.retrieval.results import make_results

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ProtocolConfig:
    """How descriptors are turned into Recall@K (SPEC Part 2 F; Part 3 item 6)."""

    ks: tuple[int, ...] = DEFAULT_KS
    """Ranks K at which Recall@K is reported (the paper reports 1, 2, 3)."""
    database_m: float = 3.0
    """Greedy database rule: a keyframe joins iff >= this far from every entry of its scan."""
    success_m: float = 3.0
    """A retrieval is correct iff from the query's scan and its centroid is closer than this."""
    factory: str = "Flat"
    """faiss index factory string of the place database ("Flat" = exact search)."""
    metric: str = "l2"
    """"l2" (distances reported as plain L2) or "ip" (inner product)."""
    search_parameters: str = ""
    """faiss ParameterSpace settings applied before searching, e.g. "nprobe=16"."""
    store_k: int = 10
    """How many ranked results per query are kept in results.json (for the report pages)."""

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["ks"] = list(self.ks)
        return d


def database_indices(
    table: KeyframeTable, cfg: ProtocolConfig, database_ids: Sequence[str] | None
) -> tuple[np.ndarray, np.ndarray]:
    """(database, query) indices into `table`: the greedy rule, or the given database ids."""
    if database_ids is None:
        return split_database_queries(table.scans, table.centroids_world, cfg.database_m)
    position = {kid: i for i, kid in enumerate(table.ids)}
    unknown = [kid for kid in database_ids if kid not in position]
    if unknown:
        raise ValueError(f"{len(unknown)} database ids are not keyframes, e.g. {unknown[:3]}")
    db = np.array(sorted(position[kid] for kid in database_ids), np.int64)
    is_db = np.zeros(len(table), bool)
    is_db[db] = True
    return db, np.flatnonzero(~is_db)


def evaluate_descriptors(
    descriptors: np.ndarray,
    keyframes: Sequence[Mapping],
    *,
    method: str,
    dataset: dict,
    cfg: ProtocolConfig = ProtocolConfig(),
    descriptor_seconds: float = 0.0,
    database_ids: Sequence[str] | None = None,
    checkpoint: str | Path | None = None,
    config: dict | None = None,
) -> dict:
    """The results document of one evaluation.

    `descriptors` (N, D) float32, one per keyframe of `keyframes` (manifest records with id,
    scan, scene, centroid_world, cloud), in the split's keyframe order. `descriptor_seconds` is the
    caller's total time to describe all N clouds. `config` is the run's resolved configuration;
    the protocol settings are recorded beside it.
    """
    x = np.ascontiguousarray(descriptors, np.float32)
    if len(x) != len(keyframes):
        raise ValueError(f"{len(x)} descriptors for {len(keyframes)} keyframes")
    table = KeyframeTable.from_meta(keyframes)
    db_idx, q_idx = database_indices(table, cfg, database_ids)
    meta = [
        {
            "id": table.ids[i],
            "scan": str(table.scans[i]),
            "scene": str(table.scenes[i]),
            "centroid_world": table.centroids_world[i].tolist(),
            "cloud": keyframes[i].get("cloud"),
        }
        for i in range(len(table))
    ]
    start = time.perf_counter()
    db = PlaceDatabase.build(x[db_idx], [meta[i] for i in db_idx], cfg.factory, cfg.metric)
    if cfg.search_parameters:
        db.set_search_parameters(cfg.search_parameters)
    build_s = time.perf_counter() - start
    evaluation = evaluate_retrieval(
        x[q_idx],
        x[db_idx],
        [meta[i] for i in q_idx],
        [meta[i] for i in db_idx],
        ks=cfg.ks,
        success_m=cfg.success_m,
        search=db.search,
        store_k=cfg.store_k,
    )
    nq = max(len(q_idx), 1)
    timing = {
        "descriptor_s_total": float(descriptor_seconds),
        "descriptor_s_per_query": float(descriptor_seconds) / max(len(x), 1),
        "search_s_total": evaluation["search_seconds"],
        "search_s_per_query": evaluation["search_seconds"] / nq,
        "database_build_s": build_s,
    }
    is_db = np.zeros(len(table), bool)
    is_db[db_idx] = True
    kf_meta = {
        m["id"]: {"scan": m["scan"], "scene": m["scene"], "cloud": m["cloud"], "database": bool(b)}
        for m, b in zip(meta, is_db, strict=True)
    }
    r1 = evaluation["recall_at_k"].get("1")
    log.info(
        "%s: %d database, %d queries, Recall@1 %s",
        method,
        len(db_idx),
        len(q_idx),
        "n/a" if r1 is None else f"{100 * r1:.2f} %",
    )
    return make_results(
        method=method,
        evaluation=evaluation,
        dataset=dataset,
        protocol=cfg.to_dict(),
        timing=timing,
        config=config,
        keyframes=kf_meta,
        checkpoint=checkpoint,
    )
