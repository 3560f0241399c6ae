"""`cgisnet evaluate`: the paper's protocol on a split of a build → results.json.

    cgisnet evaluate --dataset BUILD --split test --method histogram --out results.json
    cgisnet evaluate --dataset BUILD --split test --descriptors test.npz --out results.json

The database is the builder's `eval/<split>.json` list (the greedy per-scan 3 m rule, SPEC F.1),
every other keyframe of the split is a query, a retrieval is correct iff it is one of the query's
true matches there (same scan, centroids < 3 m). Recall@K for K = 1, 2, 3, 5, 10, 25, per-scene
recall, top-1 statistics, timing and peak memory (`retrieval.evaluate`, `retrieval.results`).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from pathlib import Path

from cgisnet.io.config import add_config_arguments, config_from_args
from cgisnet.io.errors import ConfigError
from cgisnet.retrieval.evaluate import ProtocolConfig


@dataclass(frozen=True)
class EvaluateConfig:
    """What `cgisnet evaluate` (and `extract`, `query`) may be configured with."""

    protocol: ProtocolConfig = field(default_factory=ProtocolConfig)
    """Recall ranks, the faiss index and its search parameters."""
    batch_size: int = 16
    """Clouds read and handed to the describer at a time."""

    def __post_init__(self) -> None:
        if self.batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {self.batch_size}")


PRESETS = {"default": EvaluateConfig()}


def add_method_arguments(parser: argparse.ArgumentParser, required: bool = True) -> None:
    """--method, --device, --no-progress (shared by extract, evaluate and query)."""
    parser.add_argument(
        "--method",
        required=required,
        help="'random', 'histogram' or the path of a stage-2 checkpoint",
    )
    parser.add_argument("--device", default="auto", help="cpu, cuda, cuda:N or auto (checkpoints)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def check_device(name: str) -> str:
    """`--device` as given, when it is one the commands can run on (auto, cpu, cuda, cuda:N);
    torch knows more device types (mps, meta, …) that would fail deep in a run."""
    kind, _, index = name.partition(":")
    if name in ("auto", "cpu", "cuda") or (kind == "cuda" and index.isdigit()):
        return name
    raise ConfigError(f"--device {name!r}: expected auto, cpu, cuda or cuda:N")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dataset", type=Path, required=True, help="a `cgisnet build` folder")
    parser.add_argument("--split", default="test", help="split to evaluate (default test)")
    add_method_arguments(parser, required=False)
    parser.add_argument("--out", type=Path, required=True, help="results file (results.json)")
    parser.add_argument(
        "--descriptors",
        type=Path,
        help="reuse descriptors saved by `cgisnet extract` instead of describing (then --method "
        "is optional)",
    )
    parser.add_argument("--name", help="method name in results.json (default: the describer's)")
    add_config_arguments(parser, PRESETS, "default")


def summary_line(results: dict, path: Path) -> str:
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


def run(args: argparse.Namespace) -> int:
    from cgisnet.retrieval.describer import is_checkpoint_spec, load_describer
    from cgisnet.retrieval.evaluate import EvaluationSplit, evaluate_split
    from cgisnet.retrieval.extract import aligned_to, load_descriptors

    cfg = config_from_args(args, EvaluateConfig, PRESETS)
    check_device(args.device)
    if args.method is None and args.descriptors is None:
        raise ConfigError("give --method or --descriptors")
    if args.descriptors is not None:
        split = EvaluationSplit.open(args.dataset, args.split)
        saved = load_descriptors(args.descriptors)
        x = aligned_to(saved, [kf.id for kf in split.keyframes], args.descriptors)
        config = {**saved.config, "descriptors": str(args.descriptors)}
        spec = config.get("method_spec", args.method)
        checkpoint = spec if spec and is_checkpoint_spec(spec) else None
        seconds = saved.seconds_per_cloud * len(x)
        name = args.name or saved.method
        results = split.evaluate(x, seconds, name, args.out, cfg.protocol, config, checkpoint)
    else:
        describer = load_describer(args.method, args.device)
        spec = str(args.method)
        results = evaluate_split(
            args.dataset,
            args.split,
            describer,
            args.out,
            cfg.protocol,
            cfg.batch_size,
            name=args.name,
            config={"method_spec": spec},
            checkpoint=spec if is_checkpoint_spec(spec) else None,
            progress=not args.no_progress,
        )
    print(summary_line(results, args.out))
    return 0
