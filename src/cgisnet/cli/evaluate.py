"""`cgisnet evaluate`: the paper's protocol on a split of a build → results.json.

    cgisnet evaluate --dataset BUILD --split test --method histogram --out results.json
    cgisnet evaluate --dataset BUILD --split test --descriptors test.npz --out results.json

The database is the builder's `eval/<split>.json` list (the greedy per-scan 3 m rule,
docs/paper.md F.1), every other keyframe of the split is a query, a retrieval is correct iff it
is one of the query's true matches there (same scan, centroids < 3 m). Recall@K for K = 1, 2, 3,
5, 10, 25, per-scene recall, top-1 statistics, timing and peak memory (`retrieval.evaluate`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from cgisnet.cli.options import (
    add_config_arguments,
    add_method_arguments,
    check_device,
    config_from_args,
    with_rerank_k,
)
from cgisnet.io.errors import ConfigError
from cgisnet.retrieval.evaluate import PRESETS, EvaluateConfig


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
    parser.add_argument(
        "--rerank",
        type=int,
        metavar="K",
        help="re-rank each query's top K by registration and report the pose (the same as "
        "--set rerank.k=K)",
    )
    add_config_arguments(parser, PRESETS, "default")


def run(args: argparse.Namespace) -> int:
    from cgisnet.methods.evaluation import evaluate_method, evaluate_saved
    from cgisnet.retrieval.results import results_line

    cfg = config_from_args(args, EvaluateConfig, PRESETS)
    check_device(args.device)
    if args.method is None and args.descriptors is None:
        raise ConfigError("give --method or --descriptors")
    if args.rerank is not None:
        cfg = with_rerank_k(cfg, args.rerank)
    if args.descriptors is not None and cfg.rerank.k == 0:
        results = evaluate_saved(
            args.dataset,
            args.split,
            args.descriptors,
            args.out,
            cfg.protocol,
            args.method,
            args.name,
        )
    else:
        evaluate = evaluate_method
        if cfg.rerank.k > 0:
            from cgisnet.methods.rerank_evaluation import evaluate_reranked

            if args.method is None:
                raise ConfigError("re-ranking describes the split again: give --method")
            evaluate = evaluate_reranked
        results = evaluate(
            args.dataset,
            args.split,
            args.method,
            args.out,
            cfg,
            args.device,
            args.name,
            progress=not args.no_progress,
        )
    print(results_line(results, args.out))
    if cfg.rerank.k > 0:
        from cgisnet.methods.rerank_metrics import rerank_line

        print(rerank_line(results))
    return 0
