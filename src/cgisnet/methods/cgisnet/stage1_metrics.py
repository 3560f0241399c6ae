"""Segmentation metrics from a confusion matrix, honest chance levels, and the confusion plot.

Conventions: `conf[t, p]` counts valid points of ground-truth class t predicted as p. IoU_c =
TP / (TP + FP + FN); the mIoU averages the classes **present** in the ground truth (a class absent
from the split has no IoU, it is reported as None).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from cgisnet.io.atomic import atomic_save_png
from cgisnet.io.labels import BENCHMARK_CLASS_NAMES


def per_class_iou(conf: np.ndarray) -> np.ndarray:
    """(C,) float64 IoU per class; NaN for classes absent from the ground truth."""
    conf = np.asarray(conf, np.float64)
    tp = np.diag(conf)
    gt, pred = conf.sum(axis=1), conf.sum(axis=0)
    union = gt + pred - tp
    iou = np.divide(tp, union, out=np.zeros_like(tp), where=union > 0)
    return np.where(gt > 0, iou, np.nan)


def class_names(num_classes: int) -> list[str]:
    """ScanNet-20 names for 20 classes, else `class_<i>`."""
    if num_classes == len(BENCHMARK_CLASS_NAMES):
        return list(BENCHMARK_CLASS_NAMES)
    return [f"class_{i}" for i in range(num_classes)]


def iou_metrics(conf: np.ndarray, prefix: str = "val_") -> dict[str, Any]:
    """mIoU (present classes), overall accuracy, per-class IoU by name, points per class, matrix."""
    conf = np.asarray(conf, np.int64)
    total = int(conf.sum())
    iou = per_class_iou(conf)
    present = ~np.isnan(iou)
    names = class_names(len(conf))
    return {
        f"{prefix}miou": float(iou[present].mean()) if present.any() else None,
        f"{prefix}accuracy": float(np.trace(conf) / total) if total else None,
        f"{prefix}classes_present": int(present.sum()),
        f"{prefix}points": total,
        f"{prefix}iou": {
            n: (None if np.isnan(v) else float(v)) for n, v in zip(names, iou, strict=True)
        },
        f"{prefix}class_points": conf.sum(axis=1).tolist(),
        f"{prefix}confusion": conf.tolist(),
    }


def chance_levels(class_points: np.ndarray, num_classes: int) -> dict[str, float]:
    """Expected mIoU (over present classes) of label-blind predictors on a split whose
    ground truth holds `class_points[c]` points of class c (N in all, P classes present):

    - `majority`: always the most frequent class → its IoU = n_max / N, all others 0;
    - `uniform_all`: uniform over the `num_classes` outputs → IoU_c = n_c / (N + n_c (K − 1));
    - `uniform_present`: uniform over the P present classes (same formula with K = P);
    - `prior`: class c drawn with its frequency p_c → IoU_c = p_c / (2 − p_c).
    """
    n = np.asarray(class_points, np.float64)
    present = n > 0
    total, p = n.sum(), int(present.sum())
    if total == 0:
        raise ValueError("no ground-truth points to compute chance levels on")
    nc = n[present]

    def uniform(k: int) -> float:
        return float(np.mean(nc / (total + nc * (k - 1))))

    freq = nc / total
    return {
        "majority": float(nc.max() / total / p),
        "uniform_all": uniform(num_classes),
        "uniform_present": uniform(p),
        "prior": float(np.mean(freq / (2.0 - freq))),
        "classes_present": p,
    }


def plot_confusion(conf: np.ndarray, out_png: str | Path, title: str = "") -> Path:
    """Row-normalised confusion matrix of the classes that occur (in truth or prediction)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    conf = np.asarray(conf, np.float64)
    shown = np.flatnonzero((conf.sum(axis=1) > 0) | (conf.sum(axis=0) > 0))
    sub = conf[np.ix_(shown, shown)]
    rows = np.maximum(sub.sum(axis=1, keepdims=True), 1.0)
    names = [class_names(len(conf))[i] for i in shown]
    size = 2.5 + 0.45 * len(shown)
    fig, ax = plt.subplots(figsize=(size + 1.0, size))
    im = ax.imshow(sub / rows, vmin=0.0, vmax=1.0, cmap="Blues")
    ax.set_xticks(range(len(shown)), names, rotation=60, ha="right", fontsize=8)
    ax.set_yticks(range(len(shown)), names, fontsize=8)
    ax.set_xlabel("predicted")
    ax.set_ylabel("ground truth (rows sum to 1)")
    ax.set_title(title, fontsize=9)
    for (i, j), v in np.ndenumerate(sub / rows):
        if v >= 0.005:
            ax.text(
                j,
                i,
                f"{v:.2f}",
                ha="center",
                va="center",
                fontsize=6,
                color="white" if v > 0.5 else "black",
            )
    fig.colorbar(im, ax=ax, fraction=0.046)
    fig.tight_layout()
    path = atomic_save_png(fig, out_png, dpi=110)
    plt.close(fig)
    return path
