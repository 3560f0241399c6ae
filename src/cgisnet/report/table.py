"""Markdown tables from results documents, in the layout of the paper's Table I.

Each of our runs is matched to a paper row by its method name (`paper_key`), and the paper's
figures (ScanNetPR test split, Ming et al., IROS 2022, Table I; each method registers its rows)
stand in columns beside ours.
Our figures are on whatever dataset the results say; the table states both.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

from cgisnet.methods.method import PaperRow
from cgisnet.methods.registry import paper_rows

PAPER_DATASET = "ScanNetPR test (paper, Table I)"

REFERENCE_ROWS: tuple[PaperRow, ...] = paper_rows()
"""Every row of our Table I, in order: each registered method's rows (`Method.paper_rows`): the
paper's, with the authors'-log rows after their method."""

PAPER_TABLE_I: tuple[PaperRow, ...] = tuple(r for r in REFERENCE_ROWS if r.source == "paper")
"""The paper's own Table I."""

_ALIASES = {
    "sift": "sift_bow",
    "siftbow": "sift_bow",
    "sift_bow_rgb": "sift_bow",
    "dh3d": "indoor_dh3d",
    "minkloc": "minkloc3d",
    "pnv": "pointnetvlad",
    "default": "cgisnet",
    "paper": "cgisnet",
    "cgis_net": "cgisnet",
    "cgisnet_default": "cgisnet",
    "cgisnet_paper": "cgisnet",
}
_ABLATIONS = {
    "no_colour": ("no_colour", "no_color", "wo_colour", "wo_color", "without_colour", "nocolor"),
    "no_geometry": ("no_geometry", "wo_geometry", "without_geometry", "3_layer_feat"),
    "no_semantics": ("no_semantics", "wo_semantics", "without_semantics", "from_scratch"),
    "fixed_density": ("fixed_density", "fixed_4096", "fixed"),
}


def normalise_name(method: str) -> str:
    return re.sub(r"[^a-z0-9]+", "_", method.lower()).strip("_")


def paper_key(method: str) -> str | None:
    """The reference row a method name refers to (e.g. "CGiS-Net w/o colour" →
    cgisnet_no_colour; "NetVLAD (VGG16-HED, 32768-d, triplet)" → netvlad_triplet, any other
    NetVLAD → netvlad, the paper's reduction + lazy quadruplet variant)."""
    name = normalise_name(method)
    name = _ALIASES.get(name, name)
    if name.startswith("netvlad"):
        words = set(name.split("_"))
        return "netvlad_triplet" if "triplet" in words and "quadruplet" not in words else "netvlad"
    keys = {row.key for row in REFERENCE_ROWS}
    if name in keys:
        return name
    for key in sorted(
        keys, key=len, reverse=True
    ):  # a baseline under a preset: "PointNetVLAD (demo)"
        if not key.startswith("cgisnet") and name.startswith(f"{key}_"):
            return key
    cgis = re.match(r"^cgis_?net", name) is not None
    suffix = re.sub(r"^(cgis_?net_?)", "", name).replace("w_o_", "wo_")
    for ablation, spellings in _ABLATIONS.items():
        # bare ("no_semantics") or after a preset's name ("CGiS-Net (demo, w/o semantics)")
        if any(suffix == sp or (cgis and suffix.endswith(f"_{sp}")) for sp in spellings):
            return f"cgisnet_{ablation}"
    return "cgisnet" if cgis else None  # CGiS-Net under any preset, e.g. "CGiS-Net (demo)"


def _pct(value: float | None) -> str:
    return "—" if value is None else f"{100.0 * value:.2f}"


def _num(value: float | None, fmt: str) -> str:
    return "—" if value is None else format(value, fmt)


def dataset_label(results: dict) -> str:
    ds = results.get("dataset", {})
    return f"{ds.get('name') or ds.get('root') or '?'} / {ds.get('split', '?')}"


def _recall(results: dict, k: int) -> float | None:
    return results.get("recall_at_k", {}).get(str(k))


def table_one(results_list: Sequence[dict]) -> str:
    """Table I: paper rows in the paper's order (and the authors'-log rows after their method),
    each with our runs of that method beside it."""
    lines = [
        "| Method | Input | Our dataset | R@1 | R@2 | R@3 | Paper R@1 | Paper R@2 | Paper R@3 |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    matched: set[int] = set()
    for row in REFERENCE_ROWS:
        paper = [f"{v:.2f}" for v in row.recall_percent]
        label = (
            row.label if row.source == "paper" else f"{row.label} ({row.source}, not in the paper)"
        )
        ours = [(i, r) for i, r in enumerate(results_list) if paper_key(r["method"]) == row.key]
        matched.update(i for i, _ in ours)
        if not ours:
            lines.append(f"| {label} | {row.inputs} | — | — | — | — | {' | '.join(paper)} |")
        for _, r in ours:
            rec = [_pct(_recall(r, k)) for k in (1, 2, 3)]
            lines.append(
                f"| {label} (ours: `{r['method']}`) | {row.inputs} | {dataset_label(r)} | "
                f"{' | '.join(rec)} | {' | '.join(paper)} |"
            )
            lines += _rerank_row(r, f"{label} (ours: `{r['method']}`)", row.inputs)
    for i, r in enumerate(results_list):
        if i not in matched:
            rec = [_pct(_recall(r, k)) for k in (1, 2, 3)]
            lines.append(
                f"| `{r['method']}` (no paper row) | — | {dataset_label(r)} | {' | '.join(rec)} "
                "| — | — | — |"
            )
            lines += _rerank_row(r, f"`{r['method']}` (no paper row)", "—")
    return "\n".join(lines)


def _rerank_row(results: dict, label: str, inputs: str) -> list[str]:
    """The "+ re-ranking" row of a run evaluated with `rerank.k` (none otherwise)."""
    rr = results.get("rerank")
    if not rr:
        return []
    reg = rr.get("config", {}).get("registration", {})
    how = f"top {rr.get('k')}, {reg.get('features', '?')} + {reg.get('estimator', '?')}"
    rec = [_pct(rr.get("recall_at_k", {}).get(str(k))) for k in (1, 2, 3)]
    return [
        f"| {label} + re-ranking ({how}) | {inputs} | {dataset_label(results)} | "
        f"{' | '.join(rec)} | — | — | — |"
    ]


def how_obtained(results: dict) -> str:
    """One line on how a run's figures were obtained: the describer's own `provenance` (what it
    was trained on, how long, with which weights) when it records one, else what can be said
    from the method spec."""
    config = results.get("config") or {}
    described = config.get("describer") or {}
    provenance = described.get("provenance")
    if isinstance(provenance, str) and provenance:
        return provenance
    spec = str(config.get("method_spec") or results.get("method", "?"))
    if spec == "random":
        return "no learning: random unit vectors (chance level)"
    if spec == "histogram":
        return "no learning: colour + geometry histograms of the cloud"
    checkpoint = (results.get("checkpoint") or {}).get("path") or spec
    return f"trained here: checkpoint `{checkpoint}` (its run folder holds config.json, metrics)"


def machines_line(results_list: Sequence[dict]) -> str:
    """Where the runs were evaluated (results.json `machine`): the distinct CPUs with torch's
    kernels, since a trained model's figures depend on the CPU its training ran on."""
    seen: dict[str, list[str]] = {}
    for r in results_list:
        m = r.get("machine")
        label = (
            "not recorded"
            if not isinstance(m, dict)
            else f"{m.get('cpu', '?')} ({m.get('cpu_vendor', '?')}), torch {m.get('torch', '?')} "
            f"{m.get('torch_cpu_capability', '?')} kernels, MKL_CBWR={m.get('mkl_cbwr')}, "
            f"{m.get('torch_threads', '?')} thread(s)"
        )
        seen.setdefault(label, []).append(f"`{r['method']}`")
    if len(seen) == 1:
        return f"Evaluated on: {next(iter(seen))}."
    return "Evaluated on: " + "; ".join(f"{k} ({', '.join(v)})" for k, v in seen.items()) + "."


def settings_list(results_list: Sequence[dict]) -> str:
    """Under Table I: how each of our runs was obtained and its main settings."""
    lines = []
    for r in results_list:
        described = (r.get("config") or {}).get("describer") or {}
        settings = described.get("settings")
        line = f"- `{r['method']}` ({dataset_label(r)}): {how_obtained(r)}."
        if isinstance(settings, dict) and settings:
            line += " Settings: " + ", ".join(f"{k} = {v}" for k, v in settings.items()) + "."
        lines.append(line)
    return "\n".join(lines)


def details_table(results_list: Sequence[dict]) -> str:
    """Our runs beyond Table I: more ranks, top-1 statistics, sizes, time and memory."""
    lines = [
        "| Method | Dataset | DB | Queries | R@5 | R@10 | R@25 | R@1% (K) | Top-1 same scan | "
        "Top-1 success dist. mean / max (m) | Descriptor s/query | Search s/query | Peak MiB |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in results_list:
        ds = r.get("dataset", {})
        top1 = r.get("top1", {})
        succ = top1.get("success_centroid_m", {}) or {}
        one = r.get("recall_at_top_1_percent")
        one_pct = "—" if not one else f"{_pct(one['recall'])} ({one['k']})"
        timing = r.get("timing", {})
        lines.append(
            f"| `{r['method']}` | {dataset_label(r)} | {ds.get('database', '—')} | "
            f"{ds.get('queries', '—')} | {_pct(_recall(r, 5))} | {_pct(_recall(r, 10))} | "
            f"{_pct(_recall(r, 25))} | {one_pct} | {_pct(top1.get('same_scan_fraction'))} | "
            f"{_num(succ.get('mean'), '.2f')} / {_num(succ.get('max'), '.2f')} | "
            f"{_num(timing.get('descriptor_s_per_query'), '.4f')} | "
            f"{_num(timing.get('search_s_per_query'), '.2e')} | "
            f"{_num(r.get('memory', {}).get('peak_rss_mib'), '.0f')} |"
        )
    return "\n".join(lines)


def per_scene_table(results: dict, ks: Sequence[int] = (1, 2, 3)) -> str:
    """Recall@K per scene of one run (scenes sorted by name)."""
    head = " | ".join(f"R@{k}" for k in ks)
    lines = [f"| Scene | DB | Queries | {head} |", "|---|---:|---:|" + "---:|" * len(ks)]
    for scene, s in sorted(results.get("per_scene", {}).items()):
        rec = " | ".join(_pct(s["recall_at_k"].get(str(k))) for k in ks)
        lines.append(f"| {scene} | {s['database']} | {s['queries']} | {rec} |")
    return "\n".join(lines)


def markdown_report(results_list: Sequence[dict], figures: Sequence[str] = ()) -> str:
    """The whole Markdown page: Table I with the paper beside ours, details, per-scene tables."""
    datasets = sorted({dataset_label(r) for r in results_list})
    parts = [
        "# Place recognition results",
        "",
        "## Table I — Average Recall (%)",
        "",
        f"Paper columns: the figures published for **{PAPER_DATASET}** (Ming et al., CGiS-Net, "
        "IROS 2022); a row marked *authors' log* holds figures from the authors' result logs "
        "instead (measured by them, not published in the paper). Our columns: the runs below, "
        "on **" + ", ".join(datasets) + "** — different data unless that is ScanNetPR's test "
        "split, so compare with care.",
        "",
        table_one(results_list),
        "",
        "How each of our runs was obtained:",
        "",
        settings_list(results_list),
        "",
        machines_line(results_list),
        "",
        "## Our runs in more detail",
        "",
        details_table(results_list),
        "",
    ]
    for fig in figures:
        parts += [f"![{fig}]({fig})", ""]
    for r in results_list:
        parts += [
            f"## Per scene: `{r['method']}` on {dataset_label(r)}",
            "",
            per_scene_table(r),
            "",
        ]
    return "\n".join(parts)
