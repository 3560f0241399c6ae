"""Recall@K curves (PNG, matplotlib's Agg canvas: no display, no pyplot global state)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import NullFormatter

from cgisnet.io.atomic import atomic_save_png
from cgisnet.report.table import REFERENCE_ROWS, dataset_label, paper_key


def recall_curve(results: dict) -> tuple[list[int], list[float]]:
    """(K, Recall@K in %) of one results document, K ascending."""
    items = sorted((int(k), 100.0 * v) for k, v in results["recall_at_k"].items())
    return [k for k, _ in items], [v for _, v in items]


def plot_recall_at_k(results_list: Sequence[dict], path: str | Path, paper: bool = True) -> Path:
    """One curve per run; the paper's (or the authors' log's) R@1–3 of the matching method as
    dashed hollow markers."""
    if not results_list:
        raise ValueError("plot_recall_at_k needs at least one results document")
    fig = Figure(figsize=(6.4, 4.4), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    paper_rows = {row.key: row for row in REFERENCE_ROWS}
    drawn: set[str] = set()
    all_ks: set[int] = set()
    for r in results_list:
        ks, recall = recall_curve(r)
        all_ks.update(ks)
        line = ax.plot(ks, recall, marker="o", label=f"{r['method']} ({dataset_label(r)})")[0]
        key = paper_key(r["method"])
        if paper and key in paper_rows and key not in drawn:
            drawn.add(key)
            row = paper_rows[key]
            ax.plot(
                [1, 2, 3],
                row.recall_percent,
                linestyle="--",
                marker="s",
                markerfacecolor="none",
                color=line.get_color(),
                label=f"{row.label} ({row.source}, ScanNetPR)",
            )
    ax.set_xscale("log")
    ticks = sorted(all_ks | ({1, 2, 3} if drawn else set()))
    ax.set_xticks(ticks)
    ax.set_xticklabels([str(k) for k in ticks])
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xlabel("K (number of retrieved database clouds)")
    ax.set_ylabel("Recall@K (%)")
    ax.set_ylim(0, 100)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    ax.set_title("Recall@K")
    fig.tight_layout()
    return atomic_save_png(fig, path)
