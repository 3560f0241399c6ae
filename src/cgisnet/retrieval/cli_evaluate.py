"""`cgisnet evaluate`: the paper's protocol on a split of a build → results.json.

    cgisnet evaluate --dataset BUILD --split test --method histogram --out results.json
    cgisnet evaluate --dataset BUILD --split test --descriptors test.npz --out results.json

The database is the builder's `eval/<split>.json` list (the greedy per-scan 3 m rule, SPEC F.1),
every other keyframe of the split is a query, a retrieval is correct iff from the query's scan with
centroids < 3 m apart (thresholds as the eval file records them). Recall@K for K = 1, 2, 3, 5, 10,
25, per-scene recall, top-1 statistics, timing and peak memory are computed by
`retrieval.evaluate.evaluate_descriptors` and written by `retrieval.results.write_results`.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from cgisnet.errors import FormatError
from cgisnet.retrieval.cli_extract import add_method_arguments

log = logging.getLogger(__name__)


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
    parser.add_argument("--factory", default="Flat", help="faiss index factory (default Flat)")
    parser.add_argument("--name", help="method name in results.json (default: the describer's)")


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
    from cgisnet.baselines.describer import is_checkpoint_spec, load_describer
    from cgisnet.retrieval.evaluate import ProtocolConfig, evaluate_descriptors
    from cgisnet.retrieval.extract import (
        DatasetError,
        aligned_to,
        describe_batches,
        eval_ground_truth,
        load_descriptors,
        open_split,
    )
    from cgisnet.retrieval.results import write_results

    if args.method is None and args.descriptors is None:
        print("cgisnet evaluate: error: give --method or --descriptors", file=sys.stderr)
        return 2
    try:
        build = open_split(args.dataset, args.split)
        truth = eval_ground_truth(build)
        if args.descriptors is not None:
            saved = load_descriptors(args.descriptors)
            x = aligned_to(saved, build.keys, args.descriptors)
            seconds = saved.seconds_per_cloud * len(x)
            name, config = saved.method, dict(saved.config)
            spec = config.get("method_spec", args.method)
            config["descriptors"] = str(args.descriptors)
        else:
            describer = load_describer(args.method, args.device)
            x, seconds = describe_batches(describer, build, args.batch_size, not args.no_progress)
            name, spec = describer.name, str(args.method)
            config = {"describer": describer.config(), "method_spec": spec}
        cfg = ProtocolConfig(
            database_m=float(truth.get("database_m", 3.0)),
            success_m=float(truth.get("success_m", 3.0)),
            factory=args.factory,
        )
        config["build"] = {
            "config": build.manifest.get("config"),
            "config_hash": build.manifest.get("config_hash"),
        }
        results = evaluate_descriptors(
            x,
            build.keyframes,
            method=args.name or name,
            dataset={"root": build.root.resolve().as_posix(), "split": args.split},
            cfg=cfg,
            descriptor_seconds=seconds,
            database_ids=truth["database"],
            checkpoint=spec if spec is not None and is_checkpoint_spec(spec) else None,
            config=config,
        )
        write_results(args.out, results)
    except (DatasetError, FormatError, FileNotFoundError, RuntimeError, ValueError) as exc:
        print(f"cgisnet evaluate: error: {exc}", file=sys.stderr)
        return 1
    print(summary_line(results, args.out))
    return 0
