"""The results document of a benchmark run (`cgisnet bench` -> docs/bench.md).

For every split evaluated: Recall@1/2/3/5/10 of every method and why its top-1 retrievals failed
(`retrieval.results.top1_failures`); the stage-2 learning curves (loss, share of tuples with a
non-zero loss, val Recall@1 per epoch) as a figure and the CGiS-Net run's numbers; the time of
every step; and a reading of the numbers, stated as measured.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

from cgisnet.io.atomic import atomic_write_text
from cgisnet.io.layout import RunLayout
from cgisnet.retrieval.results import read_results, top1_failures
from cgisnet.train.records import MetricsLog

KS = (1, 2, 3, 5, 10)
"""Ranks of the recall tables."""
LEARNED = "cgisnet"
"""The method the reading is about."""


def _pct(x: float | None) -> str:
    return "–" if x is None else f"{100 * x:.2f}"


def recall_table(results: Mapping[str, dict]) -> str:
    lines = [
        "| method | " + " | ".join(f"R@{k}" for k in KS) + " | database | queries |",
        "|---|" + "---:|" * (len(KS) + 2),
    ]
    for r in results.values():
        rk = r["recall_at_k"]
        cells = " | ".join(_pct(rk.get(str(k))) for k in KS)
        lines.append(
            f"| {r['method']} | {cells} | {r['counts']['database']} | {r['counts']['queries']} |"
        )
    return "\n".join(lines)


def failure_table(results: Mapping[str, dict]) -> str:
    lines = [
        "| method | top-1 failures | other scene | rescan of the right room | "
        "right scan, too far |",
        "|---|---:|---:|---:|---:|",
    ]
    for r in results.values():
        f = top1_failures(r)
        total = sum(f.values())
        lines.append(
            f"| {r['method']} | {total} | {f['other_scene']} | {f['rescan']} | {f['too_far']} |"
        )
    return "\n".join(lines)


def plot_learning_curves(runs: Mapping[str, list[dict]], out_png: Path) -> Path:
    """Loss, non-zero-loss share and val Recall@1 against epoch, a line per stage-2 run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cgisnet.io.atomic import atomic_save_png

    keys = (
        ("loss", "loss"),
        ("active_fraction", "tuples with a non-zero loss"),
        ("val_recall_at_1", "val Recall@1"),
    )
    fig, axes = plt.subplots(1, len(keys), figsize=(4.2 * len(keys), 3.2), squeeze=False)
    for ax, (key, title) in zip(axes[0], keys, strict=True):
        for name, records in runs.items():
            pts = [(r["epoch"], r[key]) for r in records if r.get(key) is not None]
            if pts:
                ax.plot(*zip(*pts, strict=True), marker=".", label=name)
        ax.set_title(title)
        ax.set_xlabel("epoch")
        ax.grid(alpha=0.3)
    axes[0][-1].legend(fontsize=8)
    fig.tight_layout()
    path = atomic_save_png(fig, out_png, dpi=110)
    plt.close(fig)
    return path


def curve_table(records: Sequence[dict]) -> str:
    lines = ["| epoch | loss | non-zero loss | val R@1 | lr |", "|---:|---:|---:|---:|---:|"]
    for r in records:
        loss = "–" if r.get("loss") is None else f"{r['loss']:.4f}"
        active = "–" if r.get("active_fraction") is None else f"{100 * r['active_fraction']:.0f} %"
        lines.append(
            f"| {r['epoch']} | {loss} | {active} | {_pct(r.get('val_recall_at_1'))} | "
            f"{r.get('lr', 0):.2e} |"
        )
    return "\n".join(lines)


def reading(results: Mapping[str, Mapping[str, dict]]) -> str:
    """What the numbers say, sentence by sentence, with the numbers."""
    out = []
    r1 = {s: {m: r["recall_at_k"]["1"] for m, r in rs.items()} for s, rs in results.items()}
    for split, recalls in r1.items():
        if LEARNED in recalls and "histogram" in recalls:
            diff = 100 * (recalls[LEARNED] - recalls["histogram"])
            verdict = "above" if diff > 0 else "below" if diff < 0 else "level with"
            out.append(
                f"- {split}: CGiS-Net R@1 {_pct(recalls[LEARNED])} % is {verdict} the "
                f"histogram's {_pct(recalls['histogram'])} % ({diff:+.2f} points)."
            )
    if "train" in r1 and LEARNED in r1["train"]:
        fit = r1["train"][LEARNED]
        out.append(
            f"- Fitting: CGiS-Net reaches {_pct(fit)} % R@1 on its own train split "
            f"(target ≥ 90 %: {'met' if fit >= 0.9 else 'not met'})."
        )
    if "test" in r1:
        order = sorted(r1["test"].items(), key=lambda kv: -kv[1])
        names = {m: r["method"] for m, r in results["test"].items()}
        out.append(
            "- Test ordering as measured: "
            + " > ".join(f"{names[m]} ({_pct(v)})" for m, v in order)
            + "."
        )
    return "\n".join(out)


def write_results_doc(
    path: Path,
    result_paths: Mapping[str, Mapping[str, Path]],
    run_dirs: Mapping[str, Path],
    seconds: Mapping[str, float],
    about: Sequence[str],
) -> Path:
    """Write the document to `path` (figures into `path.parent/images`); returns `path`."""
    results = {s: {m: read_results(p) for m, p in ms.items()} for s, ms in result_paths.items()}
    curves = {m: MetricsLog(RunLayout(d).metrics).read() for m, d in run_dirs.items()}
    png = plot_learning_curves(curves, path.parent / "images" / "bench_curves.png")
    parts = [
        "# Results of `cgisnet bench`",
        "",
        "Written by `cgisnet bench`; every number below is from that run.",
        "",
        *about,
        "",
    ]
    parts += ["## Recall@K (%)", ""]
    for split, rs in results.items():
        parts += [f"### {split} split", "", recall_table(rs), ""]
    parts += [
        "## Why top-1 retrievals failed",
        "",
        "A retrieval is correct only from the query's own scan within the success radius "
        "(docs/paper.md F.1), so another scan of the same room counts as a failure.",
        "",
    ]
    for split, rs in results.items():
        parts += [f"### {split} split", "", failure_table(rs), ""]
    parts += [
        "## Learning curves (stage 2)",
        "",
        f"![stage-2 learning curves]({png.relative_to(path.parent).as_posix()})",
        "",
    ]
    if curves.get(LEARNED):
        parts += [
            "CGiS-Net, per epoch (epoch 0: the untrained head):",
            "",
            curve_table(curves[LEARNED]),
            "",
        ]
    parts += ["## Time per step (s)", "", "| step | seconds |", "|---|---:|"]
    parts += [f"| {name} | {s:.0f} |" for name, s in seconds.items()]
    parts += [
        f"| total | {sum(seconds.values()):.0f} |",
        "",
        "## Reading",
        "",
        reading(results),
        "",
    ]
    atomic_write_text(path, "\n".join(parts))
    return path
