"""`results.json`: the one artifact of an evaluation, from which every report is made.

Layout (format "cgisnet.results/1"; keys sorted, floats rounded to `FLOAT_DECIMALS` places, so
two evaluations of the same checkpoint give byte-identical files apart from `VOLATILE_KEYS`):

    format              "cgisnet.results/1"
    method              the method's name (e.g. "cgisnet", "cgisnet_no_colour"; see report.table)
    checkpoint          {"path": str | null, "sha256": str | null}
    dataset             {"name", "root", "split", "database": int, "queries": int}
    protocol            {"ks", "database_m", "success_m", "factory", "metric", "search_parameters"}
    counts              {"database", "queries", "unanswerable_queries", "success_m"}
    recall_at_k         {"1": fraction in [0, 1], "2": ..., ...}   (fractions, not percent)
    recall_at_top_1_percent  {"k": int, "recall": fraction} or null (database < 100 entries)
    per_scene           {scene: {"queries", "database", "recall_at_k": {...}}}
    top1                {"same_scan_fraction", "success_centroid_m": {count, mean, median, max},
                         "same_scan_centroid_m", "descriptor_l2_success", "descriptor_l2_failure"}
    timing              {"descriptor_s_per_query", "search_s_per_query", "descriptor_s_total",
                         "search_s_total", "database_build_s"}            (volatile)
    memory              {"peak_rss_mib"}                                   (volatile)
    machine             {"cpu", "cpu_vendor", "cpu_count", "torch", "torch_cpu_capability",
                         "mkl_cbwr", "torch_threads", "python"} (volatile; `io.machine`; absent
                         in files written before it)
    config              the resolved configuration of the run (any JSON object)
    keyframes           {id: {"scan", "scene", "cloud", "database": bool}} (clouds relative to root)
    queries             [{"id", "retrieved": [db ids], "descriptor_l2": [index distances: plain
                          L2, or inner products for metric "ip"], "centroid_m":
                          [m or null if another scan], "success": [bool], "first_correct_rank":
                          int (1-based) or null, "answerable": bool}], in query order
"""

from __future__ import annotations

import json
import resource
import sys
from pathlib import Path
from typing import Any

from cgisnet.io.atomic import atomic_write_bytes
from cgisnet.io.errors import FormatError
from cgisnet.io.hashing import file_sha256
from cgisnet.io.jsonio import read_json, to_jsonable
from cgisnet.io.machine import machine_info

RESULTS_FORMAT = "cgisnet.results/1"
FLOAT_DECIMALS = 6
VOLATILE_KEYS = ("timing", "memory", "machine")
"""Fields that legitimately differ between two runs of the same evaluation."""

_REQUIRED = {
    "format": str,
    "method": str,
    "checkpoint": dict,
    "dataset": dict,
    "protocol": dict,
    "counts": dict,
    "recall_at_k": dict,
    "per_scene": dict,
    "top1": dict,
    "timing": dict,
    "memory": dict,
    "config": dict,
    "keyframes": dict,
    "queries": list,
}
_QUERY_KEYS = ("id", "retrieved", "descriptor_l2", "success", "answerable")


def peak_memory_mib() -> float:
    """Peak resident memory of this process so far (getrusage maxrss), MiB."""
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / (1024.0 * 1024.0) if sys.platform == "darwin" else rss / 1024.0  # bytes vs KiB


def _rounded(obj: Any) -> Any:
    """Plain JSON types with floats rounded; non-finite floats become null."""
    return to_jsonable(obj, decimals=FLOAT_DECIMALS, nonfinite="null")


def make_results(
    *,
    method: str,
    evaluation: dict,
    dataset: dict,
    protocol: dict,
    timing: dict,
    config: dict | None = None,
    keyframes: dict | None = None,
    checkpoint: str | Path | None = None,
    memory_mib: float | None = None,
) -> dict:
    """The results document from `protocol.evaluate_retrieval`'s output and the run's context.

    `dataset` needs at least "root" and "split" (database/query counts are filled in);
    `checkpoint`, if given and a file, is hashed.
    """
    ckpt_path = None if checkpoint is None else Path(checkpoint)
    counts = evaluation["counts"]
    return _rounded(
        {
            "format": RESULTS_FORMAT,
            "method": str(method),
            "checkpoint": {
                "path": None if ckpt_path is None else ckpt_path.as_posix(),
                "sha256": file_sha256(ckpt_path) if ckpt_path and ckpt_path.is_file() else None,
            },
            "dataset": {
                **dataset,
                "name": dataset.get("name") or Path(str(dataset.get("root", ""))).name,
                "database": counts["database"],
                "queries": counts["queries"],
            },
            "protocol": protocol,
            "counts": counts,
            "recall_at_k": evaluation["recall_at_k"],
            "recall_at_top_1_percent": evaluation.get("recall_at_top_1_percent"),
            "per_scene": evaluation["per_scene"],
            "top1": evaluation["top1"],
            "timing": timing,
            "memory": {"peak_rss_mib": peak_memory_mib() if memory_mib is None else memory_mib},
            "machine": machine_info(),
            "config": config or {},
            "keyframes": keyframes or {},
            "queries": evaluation["queries"],
        }
    )


def results_bytes(results: dict) -> bytes:
    """Deterministic bytes: sorted keys, rounded floats, one space indent, trailing newline."""
    return (
        json.dumps(_rounded(results), sort_keys=True, indent=1, allow_nan=False) + "\n"
    ).encode()


def write_results(path: str | Path, results: dict) -> Path:
    """Validate and write `results.json` atomically; returns the path."""
    path = Path(path)
    validate_results(_rounded(results), path)
    atomic_write_bytes(path, results_bytes(results))
    return path


def read_results(path: str | Path) -> dict:
    """Read and validate a `results.json`; a malformed file is a FormatError naming the field."""
    path = Path(path)
    results = read_json(path, "a results.json")
    validate_results(results, path)
    return results


def stable_part(results: dict) -> dict:
    """The results without the fields that differ between reruns (timing, memory)."""
    return {k: v for k, v in results.items() if k not in VOLATILE_KEYS}


def validate_results(results: Any, path: str | Path = "<results>") -> None:
    """Raise FormatError(path, field, ...) unless `results` follows the layout above."""
    if not isinstance(results, dict):
        raise FormatError(path, "top level", "a JSON object", type(results).__name__)
    if results.get("format") != RESULTS_FORMAT:
        raise FormatError(path, "format", RESULTS_FORMAT, repr(results.get("format")))
    for key, kind in _REQUIRED.items():
        if not isinstance(results.get(key), kind):
            raise FormatError(path, key, kind.__name__, type(results.get(key)).__name__)
    for k, v in results["recall_at_k"].items():
        if not k.isdigit() or not isinstance(v, int | float) or not 0.0 <= v <= 1.0:
            raise FormatError(path, f"recall_at_k.{k}", "a fraction in [0, 1] under an integer K")
    for key in ("database", "queries"):
        if not isinstance(results["dataset"].get(key), int):
            raise FormatError(path, f"dataset.{key}", "an integer count")
    if len(results["queries"]) != results["dataset"]["queries"]:
        raise FormatError(
            path,
            "queries",
            f"{results['dataset']['queries']} entries",
            str(len(results["queries"])),
        )
    known = results["keyframes"]
    for n, q in enumerate(results["queries"]):
        _validate_query(q, f"queries[{n}]", known, path)


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _is_rank(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= 1


# What the report reads of a query entry: (field, test of the value, what was expected).
_QUERY_FIELDS = (
    ("id", lambda v: isinstance(v, str), "a keyframe id (string)"),
    (
        "retrieved",
        lambda v: isinstance(v, list) and all(isinstance(i, str) for i in v),
        "a list of keyframe ids",
    ),
    (
        "success",
        lambda v: isinstance(v, list) and all(isinstance(b, bool) for b in v),
        "a list of booleans",
    ),
    (
        "descriptor_l2",
        lambda v: isinstance(v, list) and all(map(_is_number, v)),
        "a list of numbers",
    ),
    ("answerable", lambda v: isinstance(v, bool), "a boolean"),
)


def _validate_query(q: Any, where: str, known: dict, path: str | Path) -> None:
    """One entry of `queries`: the fields the report reads, with their types and lengths (a
    null or a string there would crash the report with a TypeError far from the file)."""
    if not isinstance(q, dict) or any(key not in q for key in _QUERY_KEYS):
        raise FormatError(path, where, f"an object with keys {list(_QUERY_KEYS)}")
    for key, ok, expected in _QUERY_FIELDS:
        if not ok(q[key]):
            raise FormatError(path, f"{where}.{key}", expected, _shown(q[key]))
    if not len(q["retrieved"]) == len(q["success"]) == len(q["descriptor_l2"]):
        raise FormatError(path, where, "retrieved/success/descriptor_l2 alike long")
    centroid_m = q.get("centroid_m")
    if centroid_m is not None:
        if not isinstance(centroid_m, list) or not all(
            c is None or _is_number(c) for c in centroid_m
        ):
            raise FormatError(
                path, f"{where}.centroid_m", "a list of numbers or nulls", _shown(centroid_m)
            )
        if len(centroid_m) != len(q["retrieved"]):
            raise FormatError(
                path,
                f"{where}.centroid_m",
                "one per retrieved",
                f"{len(centroid_m)} for {len(q['retrieved'])}",
            )
    rank = q.get("first_correct_rank")
    if rank is not None and not _is_rank(rank):
        raise FormatError(
            path, f"{where}.first_correct_rank", "an integer >= 1 or null", _shown(rank)
        )
    if known and any(i not in known for i in [q["id"], *q["retrieved"]]):
        raise FormatError(path, where, "ids listed under keyframes")


def _shown(value: Any) -> str:
    """A found value as an error shows it: as JSON, cut short."""
    text = json.dumps(value)
    return text if len(text) <= 40 else f"{text[:37]}..."


def top1_failures(results: dict) -> dict[str, int]:
    """Why top-1 retrievals failed, counted over answerable queries: `rescan` (another scan of the
    query's scene — the protocol counts it wrong), `too_far` (the right scan, centroids at least
    `success_m` apart) and `other_scene`."""
    keyframes = results["keyframes"]
    counts = {"other_scene": 0, "rescan": 0, "too_far": 0}
    for q in results["queries"]:
        if not q["answerable"] or q["success"][0]:
            continue
        query, top = keyframes[q["id"]], keyframes[q["retrieved"][0]]
        if top["scan"] == query["scan"]:
            counts["too_far"] += 1
        elif top["scene"] == query["scene"]:
            counts["rescan"] += 1
        else:
            counts["other_scene"] += 1
    return counts


def results_line(results: dict, path: Path) -> str:
    """One line: method, R@1/R@2/R@3 in percent, database / query counts, where it went."""
    recall = results["recall_at_k"]
    rs = " ".join(
        f"R@{k} {100 * recall[str(k)]:.2f}%" for k in (1, 2, 3) if recall.get(str(k)) is not None
    )
    counts = results["counts"]
    return (
        f"{results['method']} on {results['dataset']['split']}: {rs} "
        f"({counts['database']} database, {counts['queries']} queries) -> {path}"
    )
