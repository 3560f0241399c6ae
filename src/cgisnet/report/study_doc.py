"""The data-scaling study's document (`cgisnet study` → docs/results.md) and its two figures.

Per train-set size: Recall@1 of every method on the test, val and train splits (the same val and
test rooms at every size), the test split's failure breakdown, CGiS-Net's learning curve, the
wall and CPU time it took; the recall-against-rooms figure; the world's calibration table beside
ScanNetPR's published figures (the largest size's build, `stats.md`); a reading of the numbers,
stated as measured.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from cgisnet.io.atomic import atomic_write_text
from cgisnet.io.layout import RunLayout
from cgisnet.io.machine import machine_info
from cgisnet.report.results_doc import failure_table
from cgisnet.retrieval.results import read_results
from cgisnet.train.records import MetricsLog

SPLITS = ("test", "val", "train")
LEARNED = "cgisnet"
REFERENCE = "histogram"


def _pct(x: float | None) -> str:
    return "–" if x is None else f"{100 * x:.1f}"


def study_results(out: Path, record: Mapping) -> dict[int, dict[str, dict[str, dict]]]:
    """rooms → split → method → results document, for every size the record has."""
    table: dict[int, dict[str, dict[str, dict]]] = {}
    for rooms, size in sorted(record["sizes"].items(), key=lambda kv: int(kv[0])):
        table[int(rooms)] = {
            split: {m: read_results(out / p) for m, p in methods.items()}
            for split, methods in size["results"].items()
        }
    return table


def recall_at_1(results: Mapping[int, Mapping[str, Mapping[str, dict]]], split: str, method: str):
    """[(rooms, R@1)] of `method` on `split` over the sizes that have it."""
    return [
        (rooms, by_split[split][method]["recall_at_k"]["1"])
        for rooms, by_split in results.items()
        if method in by_split.get(split, {})
    ]


def scaling_table(results: Mapping[int, Mapping[str, Mapping[str, dict]]], record: Mapping) -> str:
    methods = list(next(iter(results.values()))["test"])
    head = "| train rooms | train keyframes | " + " | ".join(
        f"{m} test / val / train" for m in methods
    )
    lines = [head + " | hours (wall / CPU) |", "|---:|---:|" + "---:|" * (len(methods) + 1)]
    for rooms, by_split in results.items():
        runs = record["sizes"][str(rooms)]["runs"]
        wall = sum(r["wall_s"] for r in runs) / 3600
        cpu = sum(r["cpu_s"] for r in runs) / 3600
        train_kf = next(iter(by_split.get("train", {}).values()), None)
        counts = None if train_kf is None else train_kf["counts"]
        n_train = "–" if counts is None else f"{counts['database'] + counts['queries']:,}"
        cells = []
        for m in methods:
            got = [by_split.get(s, {}).get(m) for s in SPLITS]
            cells.append(" / ".join(_pct(r["recall_at_k"]["1"]) if r else "–" for r in got))
        lines.append(
            f"| {rooms} | {n_train} | " + " | ".join(cells) + f" | {wall:.2f} / {cpu:.2f} |"
        )
    return "\n".join(lines)


def plot_scaling(results: Mapping, out_png: Path) -> Path:
    """Test and val Recall@1 against train rooms (log axis), a line per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods = list(next(iter(results.values()))["test"])
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, split in zip(axes, ("test", "val"), strict=True):
        for m in methods:
            points = recall_at_1(results, split, m)
            if points:
                xs, ys = zip(*points, strict=True)
                ax.plot(xs, [100 * y for y in ys], marker="o", label=m)
        ax.set_xscale("log")
        ax.set_xticks(sorted(results))
        ax.minorticks_off()  # the log axis's minor labels would crowd the sizes
        ax.set_xticklabels([str(n) for n in sorted(results)])
        ax.set_xlabel("train rooms")
        ax.set_title(f"{split} split (fixed rooms)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("Recall@1 (%)")
    axes[1].legend(fontsize=8)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png


def learning_curves(out: Path, record: Mapping) -> dict[int, list[dict]]:
    """rooms → CGiS-Net's stage-2 epoch records (metrics.jsonl)."""
    curves = {}
    for rooms, size in record["sizes"].items():
        metrics = RunLayout(out / size["folder"] / "runs" / LEARNED).metrics
        if metrics.is_file():
            curves[int(rooms)] = MetricsLog(metrics).read()
    return dict(sorted(curves.items()))


def curve_lines(curves: Mapping[int, list[dict]]) -> list[str]:
    lines = [
        "| train rooms | val R@1 per epoch (0 = untrained) | train loss per epoch |",
        "|---:|---|---|",
    ]
    for rooms, records in curves.items():
        val = " ".join(_pct(r.get("val_recall_at_1")) for r in records)
        loss = " ".join(f"{r['loss']:.3f}" for r in records if "loss" in r)
        lines.append(f"| {rooms} | {val} | {loss} |")
    return lines


def reading(results: Mapping[int, Mapping[str, Mapping[str, dict]]]) -> list[str]:
    """What the numbers say, size by size and as a trend (no judgement beyond the numbers)."""
    lines = []
    ours, ref = recall_at_1(results, "test", LEARNED), dict(recall_at_1(results, "test", REFERENCE))
    for rooms, r in ours:
        h = ref.get(rooms)
        if h is None:
            continue
        side = "above" if r > h else "below" if r < h else "equal to"
        lines.append(
            f"- {rooms} train rooms: CGiS-Net {_pct(r)} % test R@1, {side} the histogram "
            f"({_pct(h)} %) by {100 * abs(r - h):.1f} points."
        )
    if len(ours) >= 2:
        (n0, r0), (n1, r1) = ours[0], ours[-1]
        lines.append(
            f"- From {n0} to {n1} train rooms CGiS-Net's test R@1 moved {100 * (r1 - r0):+.1f} "
            f"points; the histogram, which learns nothing, moved "
            f"{100 * (ref.get(n1, 0) - ref.get(n0, 0)):+.1f} (the test rooms are the same)."
        )
    return lines


def transfer_table(out: Path, record: Mapping, results: Mapping) -> list[str]:
    """R@1 of the largest size's methods on its own test split and on each transfer target."""
    largest = max(results)
    rows = {f"test split ({largest} train rooms, in distribution)": results[largest]["test"]}
    for name, methods in record.get("transfer", {}).items():
        rows[name] = {m: read_results(out / p) for m, p in methods.items()}
    methods = list(results[largest]["test"])
    lines = [
        "| data | " + " | ".join(methods) + " | database / queries |",
        "|---|" + "---:|" * (len(methods) + 1),
    ]
    for name, by_method in rows.items():
        first = next(iter(by_method.values()))
        cells = [_pct(by_method[m]["recall_at_k"]["1"]) if m in by_method else "–" for m in methods]
        counts = f"{first['counts']['database']} / {first['counts']['queries']}"
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {counts} |")
    return lines


def paper_table(results: Mapping) -> list[str]:
    """The largest size's test R@1/2/3 of every method beside the paper's Table I row."""
    from cgisnet.report.table import REFERENCE_ROWS, paper_key

    rows = {row.key: row for row in REFERENCE_ROWS}
    largest = max(results)
    lines = [
        "| method | ours R@1 / R@2 / R@3 (test) | paper R@1 / R@2 / R@3 (ScanNetPR test) |",
        "|---|---:|---:|",
    ]
    for r in results[largest]["test"].values():
        ours = " / ".join(_pct(r["recall_at_k"].get(str(k))) for k in (1, 2, 3))
        row = rows.get(paper_key(r["method"]) or "")
        paper = "–" if row is None else " / ".join(f"{v:.2f}" for v in row.recall_percent)
        lines.append(f"| {r['method']} | {ours} | {paper} |")
    return lines


def _missing_sizes(cfg: Any, results: Mapping) -> list[str]:
    missing = [n for n in cfg.train_rooms if n not in results]
    if not missing:
        return []
    return [
        "",
        f"Not run yet (sizes of the config without a result): {', '.join(map(str, missing))}.",
    ]


def write_study_doc(cfg: Any, out: Path, record: Mapping) -> Path:
    """Write `cfg.results_md` (and its figures in `images/` beside it) from the study so far."""
    doc = Path(cfg.results_md)
    results = study_results(out, record)
    if not results:
        return doc
    figure = plot_scaling(results, doc.parent / "images" / "scaling_recall.png")
    largest = max(results)
    stats = out / f"rooms_{largest:03d}" / "scannetpr" / "stats.md"
    m = next(iter(results[largest]["test"].values())).get("machine") or machine_info()  # the run's
    lines = [
        "# Results: does CGiS-Net learn the task when the world asks what ScanNetPR asks?",
        "",
        "Made by `cgisnet study` (the data-scaling study: one world, the same val and test rooms,",
        "the whole pipeline at each train-set size). Every figure below is measured; regenerate",
        f"it with `{cfg.command}`. Machine: {m.get('cpu', '?')}, "
        f"{m.get('torch_threads', '?')} torch thread(s).",
        *_missing_sizes(cfg, results),
        "",
        "## Recall@1 against train rooms",
        "",
        f"![Recall@1 against train rooms]({figure.relative_to(doc.parent).as_posix()})",
        "",
        "Recall@1 (%) on the test, val and train splits:",
        "",
        scaling_table(results, record),
        "",
        "## Reading",
        "",
        *reading(results),
        "",
        "## Why top-1 retrievals failed (test split)",
        "",
    ]
    for rooms, by_split in results.items():
        lines += [f"### {rooms} train rooms", "", failure_table(by_split["test"]), ""]
    lines += ["## CGiS-Net's learning curves", "", *curve_lines(learning_curves(out, record)), ""]
    lines += [
        f"## The paper's methods at {largest} train rooms",
        "",
        *paper_table(results),
        "",
        "## Beyond the generator",
        "",
        "Recall@1 (%) of the largest size's models on their own test split and on data of",
        "another origin (no training on it):",
        "",
        *transfer_table(out, record, results),
        "",
    ]
    if stats.is_file():
        lines += [
            "## The world beside ScanNetPR (calibration)",
            "",
            f"The build of the largest size ({largest} train rooms):",
            "",
            stats.read_text().strip().replace("# Calibration", "### Calibration", 1),
            "",
        ]
    atomic_write_text(doc, "\n".join(lines) + "\n")
    return doc
