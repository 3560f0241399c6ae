"""`cgisnet evaluate --set rerank.k=K`: the paper's protocol before and after geometric
re-ranking of each query's top K, the pose of the top-1, the trusted-pose threshold.

The split is evaluated as `evaluation.evaluate_method` does (results.json as before, the
descriptor's Recall@K untouched); then every query's top K is registered (`registration`) and
re-ordered by registration score, and `results.json` gains a `rerank` section: Recall@K after,
the top-1's pose error against the ground-truth camera pose (a retrieval from the query's own
scan: the frames agree), the no-pose reasons, the trusted-pose threshold and the precision of the
trusted poses. The threshold is learnt on `rerank.calibration_split` (val) by the same steps
unless `rerank.trusted_score` is given; the evaluated split never chooses it.
"""

from __future__ import annotations

import logging
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from cgisnet.io.config import config_to_dict
from cgisnet.io.errors import ConfigError
from cgisnet.methods.registry import is_checkpoint_spec, load_describer
from cgisnet.methods.rerank_metrics import (
    learn_threshold,
    pose_summary,
    recall_after,
    trusted_summary,
)
from cgisnet.registration.cloud import prepare_clouds
from cgisnet.registration.config import DEFAULT_TRUSTED_SCORE, RerankConfig
from cgisnet.registration.pose import pose_error
from cgisnet.registration.rerank import pose_of, rerank
from cgisnet.retrieval.describe import describe_keyframes, read_clouds
from cgisnet.retrieval.describer import Describer, check_descriptors
from cgisnet.retrieval.evaluate import EvaluateConfig, EvaluationSplit, evaluate_descriptors
from cgisnet.retrieval.results import write_results

log = logging.getLogger(__name__)


def _describe_and_prepare(
    describer: Describer, split: EvaluationSplit, rr: RerankConfig, batch_size: int, progress: bool
):
    """(descriptors, describe seconds, prepared clouds, prepare seconds) of the split."""
    reg = rr.registration
    kfs = split.keyframes
    if reg.features == "network" and not hasattr(describer, "describe_points"):
        raise ConfigError(
            f"rerank.registration.features='network' needs a method whose network gives every "
            f"point a feature (CGiS-Net); {describer.name!r} has none: use features='fpfh'"
        )
    x = np.zeros((len(kfs), describer.dim), np.float32)
    prepared, describe_s, prepare_s = [], 0.0, 0.0
    if reg.features != "network":
        x, describe_s = describe_keyframes(
            describer, split.manifest, kfs, batch_size, progress, f"describe {split.split}"
        )
    for start in tqdm(
        range(0, len(kfs), batch_size), disable=not progress, desc=f"prepare {split.split}"
    ):
        batch = kfs[start : start + batch_size]
        clouds = read_clouds(split.manifest, batch)
        points = None
        if reg.features == "network":
            t0 = time.perf_counter()
            xb, points = describer.describe_points(clouds, [kf.id for kf in batch])
            describe_s += time.perf_counter() - t0
            x[start : start + len(batch)] = check_descriptors(
                xb, len(batch), describer.dim, describer.name
            )
        t0 = time.perf_counter()
        prepared += prepare_clouds(clouds, reg, points)
        prepare_s += time.perf_counter() - t0
    return x, describe_s, prepared, prepare_s


def _rerank_queries(
    split: EvaluationSplit,
    results: dict,
    prepared: list,
    rr: RerankConfig,
    threshold: float,
    progress: bool,
) -> tuple[list[dict], float]:
    """One record per query: the re-ranked top K, each candidate's score, the top-1's pose and
    its error; and the seconds spent registering."""
    position = {kf.id: i for i, kf in enumerate(split.keyframes)}
    truth = {q.id: set(q.matches) for q in split.truth.queries}
    records, seconds = [], 0.0
    for q in tqdm(results["queries"], disable=not progress, desc=f"re-rank {split.split}"):
        qi = position[q["id"]]
        cands = q["retrieved"][: rr.k]
        t0 = time.perf_counter()
        order, regs = rerank(prepared[qi], [prepared[position[c]] for c in cands], rr.registration)
        best = cands[order[0]] if cands else None
        top = None
        if best is not None:
            bi = position[best]
            top = pose_of(
                regs[order[0]], prepared[qi], prepared[bi], split.keyframes[bi].pose, threshold
            )
        seconds += time.perf_counter() - t0
        ranked = [cands[j] for j in order] + q["retrieved"][rr.k :]
        t_err = r_err = None
        if (
            top is not None
            and top.pose is not None
            and split.keyframes[position[best]].scan == split.keyframes[qi].scan
        ):
            t_err, r_err = pose_error(top.pose, split.keyframes[qi].pose)
        pose = (
            top.to_json()
            if top is not None
            else {"pose": None, "score": 0.0, "trusted": False, "reason": "no candidate"}
        )
        records.append(
            {
                "id": q["id"],
                "reranked": ranked,
                "scores": [regs[j].score for j in order],
                "success": [c in truth[q["id"]] for c in ranked],
                "top1": {
                    **pose,
                    "key": best,
                    "correct": best in truth[q["id"]],
                    "t_err_m": t_err,
                    "r_err_deg": r_err,
                },
            }
        )
    return records, seconds


def rerank_split(
    describer: Describer,
    dataset,
    split: str,
    cfg: EvaluateConfig,
    threshold: float,
    progress: bool = True,
    checkpoint: str | None = None,
) -> tuple[dict, list[dict], dict]:
    """(the descriptor's results document, per-query re-ranking records, timing) of a split."""
    rr = cfg.rerank
    data = EvaluationSplit.open(dataset, split)
    protocol = replace(cfg.protocol, store_k=max(cfg.protocol.store_k, rr.k))
    x, describe_s, prepared, prepare_s = _describe_and_prepare(
        describer, data, rr, cfg.batch_size, progress
    )
    doc = data.manifest.doc
    results = evaluate_descriptors(
        x,
        data.keyframes,
        data.truth,
        method=describer.name,
        dataset={"root": data.manifest.root.resolve().as_posix(), "split": split},
        cfg=protocol,
        descriptor_seconds=describe_s,
        config={
            "describer": describer.config(),
            "build": {"config": doc.get("config"), "config_hash": doc.get("config_hash")},
        },
        checkpoint=checkpoint,
    )
    records, reg_s = _rerank_queries(data, results, prepared, rr, threshold, progress)
    n = max(len(records), 1)
    timing = {
        "prepare_s_per_cloud": prepare_s / max(len(prepared), 1),
        "registration_s_per_query": reg_s / n,
    }
    return results, records, timing


def _threshold(describer, dataset, split: str, cfg: EvaluateConfig, progress: bool):
    """(threshold, how it was chosen) for the evaluation of `split`."""
    rr = cfg.rerank
    if rr.trusted_score is not None:
        return rr.trusted_score, {"source": "config"}
    if rr.calibration_split == split:
        raise ConfigError(
            f"the trusted-pose threshold is learnt on rerank.calibration_split={split!r}, the "
            "split being evaluated: evaluate another split, or give rerank.trusted_score"
        )
    manifest = EvaluationSplit.open(dataset, split).manifest
    if not manifest.split_keyframes(rr.calibration_split):
        log.warning(
            "no %s split in %s: the trusted-pose threshold is the default %.3f",
            rr.calibration_split,
            dataset,
            DEFAULT_TRUSTED_SCORE,
        )
        return DEFAULT_TRUSTED_SCORE, {"source": "default"}
    _, records, _ = rerank_split(describer, dataset, rr.calibration_split, cfg, 1.0, progress)
    t, precision, count = learn_threshold(records, rr.trusted_precision, rr.good_m, rr.good_deg)
    log.info(
        "trusted-pose threshold %.4f learnt on %s (precision %s over %d poses)",
        t,
        rr.calibration_split,
        "n/a" if precision is None else f"{precision:.3f}",
        count,
    )
    return t, {
        "source": rr.calibration_split,
        "queries": len(records),
        "precision": precision,
        "trusted": count,
        "target_precision": rr.trusted_precision,
    }


def evaluate_reranked(
    dataset: str | Path,
    split: str,
    spec: str | Path,
    out: str | Path,
    cfg: EvaluateConfig,
    device: str = "auto",
    name: str | None = None,
    progress: bool = True,
) -> dict:
    """The results document of method `spec` on `split`, with its `rerank` section, written to
    `out`."""
    rr = cfg.rerank
    if rr.k < 1:
        raise ConfigError("re-ranking needs rerank.k >= 1 (e.g. --set rerank.k=10)")
    describer = load_describer(spec, device)
    threshold, chosen = _threshold(describer, dataset, split, cfg, progress)
    text = str(spec)
    results, records, timing = rerank_split(
        describer,
        dataset,
        split,
        replace(cfg, rerank=replace(rr, trusted_score=threshold)),
        threshold,
        progress,
        text if is_checkpoint_spec(text) else None,
    )
    results["method"] = name or describer.name
    results["config"]["method_spec"] = text
    ks = [int(k) for k in results["recall_at_k"]]
    after = recall_after(records, results["recall_at_k"], ks, rr.k)
    results["rerank"] = {
        "k": rr.k,
        "config": config_to_dict(rr),
        "recall_at_k_before": results["recall_at_k"],
        "recall_at_k": after,
        "pose": pose_summary(records),
        "trusted": {
            "threshold": threshold,
            **chosen,
            **trusted_summary(records, rr.good_m, rr.good_deg),
        },
        "timing": timing,
        "queries": records,
    }
    r1b, r1a = results["recall_at_k"].get("1"), after.get("1")
    log.info(
        "%s + re-ranking (K=%d): Recall@1 %.2f %% -> %.2f %%",
        results["method"],
        rr.k,
        100 * (r1b or 0),
        100 * (r1a or 0),
    )
    write_results(out, results)
    return results
