"""What re-ranking is measured by: Recall@K after it, the top-1's pose error, the trusted-pose
threshold learnt on a calibration split and the precision of the trusted poses."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

NO_THRESHOLD = float(2**31 - 1)
"""The threshold when there is nothing to learn it from: no pose is trusted."""

POSE_BINS = ((0.25, 5.0), (0.5, 10.0))
"""(metres, degrees) bins of the share of poses within both."""


def is_good(record: dict, good_m: float, good_deg: float) -> bool:
    """The top-1 after re-ranking is a right place with a pose within (good_m, good_deg)."""
    top = record["top1"]
    return bool(
        top["correct"]
        and top["t_err_m"] is not None
        and top["t_err_m"] <= good_m
        and top["r_err_deg"] <= good_deg
    )


def learn_threshold(records: Sequence[dict], precision: float, good_m: float, good_deg: float):
    """(threshold, precision reached there, poses trusted there): the lowest registration score
    whose poses at or above it are right (`is_good`) at least `precision` of the time; if none
    gets there, the score of the highest precision. (NO_THRESHOLD, None, 0) with no pose at
    all (nothing is trusted)."""
    scored = [
        (r["top1"]["score"], is_good(r, good_m, good_deg)) for r in records if r["top1"]["pose"]
    ]
    if not scored:
        return NO_THRESHOLD, None, 0
    scores = np.array([s for s, _ in scored])
    good = np.array([g for _, g in scored], bool)
    best = None
    for t in np.unique(scores):  # ascending: the first that reaches `precision` wins
        trusted = scores >= t
        p = float(good[trusted].mean())
        if p >= precision:
            return float(t), p, int(trusted.sum())
        if best is None or p > best[1]:
            best = (float(t), p, int(trusted.sum()))
    return best


def _share(values: np.ndarray) -> float | None:
    return float(values.mean()) if len(values) else None


def pose_summary(records: Sequence[dict]) -> dict:
    """Median errors and the shares within `POSE_BINS`: over correct top-1 retrievals with a
    pose, and over every query (a wrong place or no pose counts as outside every bin)."""
    tops = [r["top1"] for r in records]
    correct = [t for t in tops if t["correct"] and t["t_err_m"] is not None]
    t_err = np.array([t["t_err_m"] for t in correct])
    r_err = np.array([t["r_err_deg"] for t in correct])
    out: dict = {
        "correct_top1_with_pose": len(correct),
        "median_t_m": float(np.median(t_err)) if len(t_err) else None,
        "median_r_deg": float(np.median(r_err)) if len(r_err) else None,
        "no_pose": sum(1 for t in tops if t["pose"] is None),
    }
    for m, deg in POSE_BINS:
        name = f"within_{m:g}m_{deg:g}deg"
        within = (t_err <= m) & (r_err <= deg)
        out[name] = _share(within)
        out[f"{name}_all_queries"] = float(within.sum()) / len(tops) if tops else None
    reasons: dict[str, int] = {}
    for t in tops:
        if t["pose"] is None and t["reason"]:
            head = t["reason"].split(":")[0].split(" (")[0]
            reasons[head] = reasons.get(head, 0) + 1
    out["no_pose_reasons"] = reasons
    return out


def trusted_summary(records: Sequence[dict], good_m: float, good_deg: float) -> dict:
    """How many poses are trusted, the share of them that are right (precision), and the share
    of right poses that are trusted (recall)."""
    trusted = [r for r in records if r["top1"]["trusted"]]
    good = [r for r in records if is_good(r, good_m, good_deg)]
    right_trusted = sum(1 for r in trusted if is_good(r, good_m, good_deg))
    return {
        "trusted": len(trusted),
        "precision": right_trusted / len(trusted) if trusted else None,
        "recall": right_trusted / len(good) if good else None,
        "good": len(good),
    }


def recall_after(
    records: Sequence[dict], before: dict[str, float], ks: Sequence[int], k: int
) -> dict[str, float]:
    """Recall@K of the re-ranked lists (ranks beyond the re-ranked `k` are the descriptor's, so
    Recall@K for K > k is as before)."""
    out = {}
    for kk in ks:
        if kk > k:
            out[str(kk)] = before[str(kk)]
            continue
        hits = [any(r["success"][:kk]) for r in records]
        out[str(kk)] = float(np.mean(hits)) if hits else 0.0
    return out


def rerank_line(results: dict) -> str:
    """One line of a re-ranked evaluation: Recall@1 before → after, the pose errors, trust."""
    rr = results.get("rerank") or {}
    before, after = rr.get("recall_at_k_before", {}), rr.get("recall_at_k", {})
    pose, trusted = rr.get("pose", {}), rr.get("trusted", {})

    def pct(v: Any) -> str:
        return "n/a" if v is None else f"{100 * v:.2f} %"

    def num(v: Any, unit: str) -> str:
        return "n/a" if v is None else f"{v:.3f} {unit}"

    return (
        f"re-ranking top {rr.get('k')}: Recall@1 {pct(before.get('1'))} -> {pct(after.get('1'))}"
        f"; correct top-1 pose median {num(pose.get('median_t_m'), 'm')} / "
        f"{num(pose.get('median_r_deg'), 'deg')}, within 0.25 m / 5 deg "
        f"{pct(pose.get('within_0.25m_5deg'))}; trusted (score >= "
        f"{trusted.get('threshold', 0):.3f}, from {trusted.get('source')}): "
        f"{trusted.get('trusted')} poses, precision {pct(trusted.get('precision'))}"
    )
