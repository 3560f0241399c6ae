"""From descriptors of a split's keyframes to `results.json` (the numbers of `cgisnet evaluate`).

`evaluate_descriptors` applies the protocol to one descriptor per keyframe: the builder's database
(`eval/<split>.json`: the greedy 3 m rule), a `PlaceDatabase` over it, every other keyframe as a
query, correct = one of the query's true matches (same scan, < 3 m), `protocol.evaluate_retrieval`.
`evaluate_split` is the whole step: describe (or read saved descriptors), evaluate, write.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cgisnet.io.artifacts import GroundTruth
from cgisnet.io.bounds import MAX_COUNT, check_between
from cgisnet.io.errors import InputError
from cgisnet.io.manifest import Keyframe, Manifest
from cgisnet.registration.config import RerankConfig
from cgisnet.retrieval.database import PlaceDatabase
from cgisnet.retrieval.describe import describe_keyframes
from cgisnet.retrieval.describer import Describer
from cgisnet.retrieval.faiss_index import METRICS, check_factory
from cgisnet.retrieval.protocol import DEFAULT_KS, KeyframeTable, evaluate_retrieval
from cgisnet.retrieval.results import make_results, write_results

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ProtocolConfig:
    """How descriptors are turned into Recall@K (docs/paper.md F; choice 6)."""

    ks: tuple[int, ...] = DEFAULT_KS
    """Ranks K at which Recall@K is reported (the paper reports 1, 2, 3)."""
    factory: str = "Flat"
    """faiss index factory string of the place database ("Flat" = exact search)."""
    metric: str = "l2"
    """"l2" (distances reported as plain L2) or "ip" (inner product)."""
    search_parameters: str = ""
    """faiss ParameterSpace settings applied before searching, e.g. "nprobe=16"."""
    store_k: int = 10
    """How many ranked results per query are kept in results.json (for the report pages)."""

    def __post_init__(self) -> None:
        # The search asks for max(ks, store_k) places, so store_k need not reach max(ks); but
        # a query with no stored place has no top-1 for the report to show.
        if not self.ks or any(k < 1 for k in self.ks):
            raise ValueError(f"ks must hold at least one rank, each >= 1, got {list(self.ks)}")
        if self.store_k < 1:
            raise ValueError(f"store_k must be >= 1, got {self.store_k}")
        check_between("store_k", max(self.store_k, *self.ks), 1, MAX_COUNT)
        if self.metric not in METRICS:
            raise ValueError(f"metric must be one of {sorted(METRICS)}, got {self.metric!r}")
        check_factory(self.factory, self.metric)

    def record(self, truth: GroundTruth) -> dict:
        """What results.json records of the protocol: these settings and the ground truth's
        thresholds (the database and success radii the builder applied)."""
        d = dataclasses.asdict(self)
        d["ks"] = list(self.ks)
        return {**d, "database_m": truth.database_m, "success_m": truth.success_m}


def split_indices(
    keyframes: Sequence[Keyframe], truth: GroundTruth
) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """(database indices, query indices, per query the database positions of its true matches),
    indices into `keyframes` and database positions into the database order."""
    position = {kf.id: i for i, kf in enumerate(keyframes)}
    unknown = [kid for kid in truth.database if kid not in position]
    if unknown:
        raise InputError(f"{len(unknown)} database ids are not keyframes, e.g. {unknown[:3]}")
    db = np.array(sorted(position[kid] for kid in truth.database), np.int64)
    is_db = np.zeros(len(keyframes), bool)
    is_db[db] = True
    queries = np.flatnonzero(~is_db)
    slot = {keyframes[i].id: j for j, i in enumerate(db)}
    listed = {q.id: q.matches for q in truth.queries}
    missing = [keyframes[i].id for i in queries if keyframes[i].id not in listed]
    if missing:
        raise InputError(f"{len(missing)} queries have no ground truth, e.g. {missing[:3]}")
    matches = [np.array([slot[m] for m in listed[keyframes[i].id]], np.int64) for i in queries]
    return db, queries, matches


def evaluate_descriptors(
    descriptors: np.ndarray,
    keyframes: Sequence[Keyframe],
    truth: GroundTruth,
    *,
    method: str,
    dataset: dict,
    cfg: ProtocolConfig = ProtocolConfig(),
    descriptor_seconds: float = 0.0,
    checkpoint: str | Path | None = None,
    config: dict | None = None,
) -> dict:
    """The results document of one evaluation.

    `descriptors` (N, D) float32, one per keyframe of `keyframes` (the split's manifest
    keyframes, in order); `truth` the split's ground truth. `descriptor_seconds` is the caller's
    total time to describe all N clouds. `config` is the run's resolved configuration; the
    protocol settings are recorded beside it.
    """
    x = np.ascontiguousarray(descriptors, np.float32)
    if len(x) != len(keyframes):
        raise ValueError(f"{len(x)} descriptors for {len(keyframes)} keyframes")
    check_factory(cfg.factory, cfg.metric, x.shape[1])
    table = KeyframeTable.from_keyframes(keyframes)
    db_idx, q_idx, matches = split_indices(keyframes, truth)
    meta = [
        {
            "id": kf.id,
            "scan": kf.scan,
            "scene": kf.scene,
            "centroid_world": kf.centroid_world.tolist(),
            "cloud": kf.cloud,
        }
        for kf in keyframes
    ]
    start = time.perf_counter()
    db = PlaceDatabase.build(x[db_idx], [meta[i] for i in db_idx], cfg.factory, cfg.metric)
    if cfg.search_parameters:
        db.set_search_parameters(cfg.search_parameters)
    build_s = time.perf_counter() - start
    evaluation = evaluate_retrieval(
        x[q_idx],
        x[db_idx],
        table.subset(q_idx),
        table.subset(db_idx),
        matches,
        ks=cfg.ks,
        success_m=truth.success_m,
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
        protocol=cfg.record(truth),
        timing=timing,
        config=config,
        keyframes=_keyframe_records(meta, db_idx),
        checkpoint=checkpoint,
    )


def _keyframe_records(meta: list[dict], db_idx: np.ndarray) -> dict:
    """results.json's `keyframes`: scan, scene, cloud and database membership of each keyframe."""
    in_db = set(db_idx.tolist())
    return {
        m["id"]: {
            "scan": m["scan"],
            "scene": m["scene"],
            "cloud": m["cloud"],
            "database": i in in_db,
        }
        for i, m in enumerate(meta)
    }


def evaluate_split(
    dataset: str | Path,
    split: str,
    describer: Describer,
    out: str | Path,
    cfg: ProtocolConfig = ProtocolConfig(),
    batch_size: int = 16,
    name: str | None = None,
    config: dict | None = None,
    checkpoint: str | Path | None = None,
    progress: bool = True,
) -> dict:
    """`cgisnet evaluate`: describe the split's keyframes, apply the protocol, write results.json
    to `out`; returns the results document."""
    split_data = EvaluationSplit.open(dataset, split)  # fails before describing if incomplete
    check_factory(cfg.factory, cfg.metric, describer.dim)  # and so does a factory of another dim
    x, seconds = describe_keyframes(
        describer,
        split_data.manifest,
        split_data.keyframes,
        batch_size,
        progress,
        f"describe {split}",
    )
    config = {"describer": describer.config(), **(config or {})}
    return split_data.evaluate(x, seconds, name or describer.name, out, cfg, config, checkpoint)


@dataclass(frozen=True)
class EvaluationSplit:
    """A split of a build with its ground truth: what an evaluation needs besides descriptors."""

    manifest: Manifest
    split: str
    keyframes: list[Keyframe]
    truth: GroundTruth

    @classmethod
    def open(cls, dataset: str | Path | Manifest, split: str) -> EvaluationSplit:
        manifest = dataset if isinstance(dataset, Manifest) else Manifest.read(dataset)
        return cls(manifest, split, manifest.require_split(split), manifest.ground_truth(split))

    def evaluate(
        self,
        x: np.ndarray,
        seconds: float,
        method: str,
        out: str | Path,
        cfg: ProtocolConfig,
        config: dict,
        checkpoint: str | Path | None = None,
    ) -> dict:
        """Evaluate descriptors (one per keyframe of the split, in order) and write results.json."""
        doc = self.manifest.doc
        config = {
            **config,
            "build": {"config": doc.get("config"), "config_hash": doc.get("config_hash")},
        }
        results = evaluate_descriptors(
            x,
            self.keyframes,
            self.truth,
            method=method,
            dataset={"root": self.manifest.root.resolve().as_posix(), "split": self.split},
            cfg=cfg,
            descriptor_seconds=seconds,
            checkpoint=checkpoint,
            config=config,
        )
        write_results(out, results)
        return results


@dataclass(frozen=True)
class EvaluateConfig:
    """What `cgisnet evaluate` (and `extract`, `query`) may be configured with."""

    protocol: ProtocolConfig = field(default_factory=ProtocolConfig)
    """Recall ranks, the faiss index and its search parameters."""
    batch_size: int = 16
    """Clouds read and handed to the describer at a time."""
    rerank: RerankConfig = field(default_factory=RerankConfig)
    """Geometric re-ranking of the top K and the query's pose (`rerank.k=0`: none)."""

    def __post_init__(self) -> None:
        if self.batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {self.batch_size}")


PRESETS = {"default": EvaluateConfig()}
"""`cgisnet evaluate`, `extract` and `query` start from `default`."""
