"""The one validation of every training task: Recall@1/2/3 on the val split, as `cgisnet evaluate`
measures it (the builder's val ground truth, the paper's protocol)."""

from __future__ import annotations

import time
from typing import Any

from cgisnet.retrieval.describe import describe_keyframes
from cgisnet.retrieval.describer import Describer
from cgisnet.retrieval.evaluate import ProtocolConfig, evaluate_descriptors
from cgisnet.train.tuple_data import TrainingData

VAL_PROTOCOL = ProtocolConfig(ks=(1, 2, 3), store_k=3)
"""Validation: the evaluation of `cgisnet evaluate`, reporting the paper's Recall@1/2/3."""


def validate(describer: Describer, data: TrainingData, batch_size: int, method: str) -> dict:
    """{"val_recall_at_1": …, "val_recall_at_2": …, "val_recall_at_3": …, "val_s": seconds} of
    `describer` on `data`'s val split ({} when it has none); `batch_size` keyframes are read and
    described at a time."""
    if not data.val_keyframes:
        return {}
    start = time.perf_counter()
    x, _ = describe_keyframes(describer, data.manifest, data.val_keyframes, batch_size, False)
    results = evaluate_descriptors(
        x,
        data.val_keyframes,
        data.val_truth,
        method=method,
        dataset={"root": data.manifest.root.as_posix(), "split": data.val_split},
        cfg=VAL_PROTOCOL,
    )
    out: dict[str, Any] = {
        f"val_recall_at_{k}": float(v) for k, v in results["recall_at_k"].items()
    }
    out["val_s"] = time.perf_counter() - start
    return out
