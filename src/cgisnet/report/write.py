"""`cgisnet report RESULTS.json [...] --out DIR`: tables, plots, figures and query pages.

Writes into DIR:

    report.md            Table I (ours beside the paper's figures), details, per-scene recall
    recall_at_k.png      Recall@K curves of every run (paper points for matching methods)
    <run>/top1.png       query / top-1 clouds side by side, framed green (success) or red
    <run>/index.html     every query with its top-k results and thumbnails, failures first

where <run> is `<method>_<dataset>_<split>` of each results file. Figures and pages need the
keyframe clouds (found through results.json's dataset root, or --data-root); without them the
tables and the plot are still written.
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cgisnet.io.atomic import atomic_write_bytes
from cgisnet.report.figures import RetrievalPair, top1_figure
from cgisnet.report.html import cloud_path, write_query_page
from cgisnet.report.plots import plot_recall_at_k
from cgisnet.report.table import markdown_report
from cgisnet.retrieval.results import read_results

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ReportConfig:
    """What `cgisnet report` draws besides the tables."""

    data_root: Path | None = None
    """Dataset folder holding the clouds (None: the root each results.json records)."""
    figure_pairs: int = 3
    """Top-1 successes and failures each shown in a method's figure (3 + 3)."""
    thumbnail_limit: int | None = None
    """Render thumbnails for the first N listed queries of each page only (None: all)."""
    thumb_px: int = 96
    """Thumbnail size, pixels."""

    def __post_init__(self) -> None:
        if self.figure_pairs < 0 or self.thumb_px < 8:
            raise ValueError("figure_pairs must be >= 0 and thumb_px >= 8")
        if self.thumbnail_limit is not None and self.thumbnail_limit < 0:
            raise ValueError(f"thumbnail_limit must be >= 0, got {self.thumbnail_limit}")


PRESETS = {"default": ReportConfig()}
"""`cgisnet report` starts from `default`."""


def run_name(results: dict, taken: set[str]) -> str:
    ds = results.get("dataset", {})
    base = re.sub(
        r"[^A-Za-z0-9._-]+", "_", f"{results['method']}_{ds.get('name')}_{ds.get('split')}"
    )
    name, n = base, 2
    while name in taken:
        name, n = f"{base}_{n}", n + 1
    taken.add(name)
    return name


def pick_pairs(results: dict, per_kind: int, data_root: Path | None = None) -> list[RetrievalPair]:
    """Up to `per_kind` top-1 successes and failures, spread evenly over the query order."""
    candidates: dict[bool, list[RetrievalPair]] = {True: [], False: []}
    for q in results["queries"]:
        if not q["retrieved"]:
            continue
        qp, rp = (
            cloud_path(results, q["id"], data_root),
            cloud_path(results, q["retrieved"][0], data_root),
        )
        if qp is None or rp is None or not qp.is_file() or not rp.is_file():
            continue
        ok = bool(q["success"][0])
        cm = (q.get("centroid_m") or [None])[0]
        candidates[ok].append(RetrievalPair(qp, rp, ok, q["id"], q["retrieved"][0], cm))
    pairs = []
    for ok in (True, False):
        pool = candidates[ok]
        if pool and per_kind > 0:
            picks = np.unique(np.linspace(0, len(pool) - 1, min(per_kind, len(pool))).round())
            pairs += [pool[int(i)] for i in picks]
    return pairs


def write_report(results_paths: list[Path], out: Path, cfg: ReportConfig | None = None) -> Path:
    """`cgisnet report`: the tables, plots, figures and query pages of some results.json files
    into `out`; returns the path of `report.md`."""
    cfg = ReportConfig() if cfg is None else cfg
    data_root, figure_pairs = cfg.data_root, cfg.figure_pairs
    thumbnail_limit, thumb_px = cfg.thumbnail_limit, cfg.thumb_px
    runs = [read_results(p) for p in results_paths]
    out.mkdir(parents=True, exist_ok=True)
    plot_recall_at_k(runs, out / "recall_at_k.png")
    figures = ["recall_at_k.png"]
    taken: set[str] = set()
    for r in runs:
        name = run_name(r, taken)
        pairs = pick_pairs(r, figure_pairs, data_root)
        if pairs:
            top1_figure(pairs, out / name / "top1.png", title=f"{r['method']}: top-1 retrievals")
            figures.append(f"{name}/top1.png")
        else:
            log.warning("%s: no readable clouds, so no top-1 figure (try --data-root)", name)
        page = write_query_page(r, out / name, data_root, thumb_px, thumbnail_limit)
        log.info("%s: query page %s", name, page)
    report = out / "report.md"
    atomic_write_bytes(report, markdown_report(runs, figures).encode("utf-8"))
    log.info("report of %d run(s) written to %s", len(runs), out)
    return report
