"""`cgisnet bench`: the pipeline at a scale that can answer "does CGiS-Net learn?" on 2 CPU cores.

A bigger world than the demo's (`BENCH`: 20 scenes × 3 scans), stage 1 and stage 2 trained long
enough to converge (the `bench` presets), CGiS-Net, w/o semantics, the histogram and random
descriptors evaluated on the test, train and val splits, and `docs/results.md` written: recalls on
every split, learning curves, the failure breakdown. `--scans DIR` runs it on any ScanNet-layout
folder instead of the generated world. `--ablations` adds the paper's other variants (w/o colour,
w/o geometry, fixed density) as steps of their own. Every step is `cgisnet.pipeline`'s:
idempotent, so a killed bench started again resumes where it stopped.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from cgisnet.demo import add_pipeline_arguments, pipeline_config
from cgisnet.pipeline import PipelineConfig, run_pipeline

ABLATIONS = ("bench_no_colour", "bench_no_geometry", "bench_fixed_density")
"""The paper's other ablations at bench scale (stage-2 presets)."""

BENCH = PipelineConfig(
    out=Path("bench"),
    scenes=20,
    scans_per_scene=3,
    stage1_preset="bench",
    stage2_preset="bench",
    no_semantics_preset="bench_no_semantics",
    splits=("test", "train", "val"),
    results_md=Path("docs/results.md"),
    title="bench",
)
"""The bench: CGiS-Net + w/o semantics + histogram + random in about 90 minutes on 2 cores."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_pipeline_arguments(parser, BENCH)
    parser.add_argument(
        "--scans",
        type=Path,
        default=None,
        help="a ScanNet-layout folder to use instead of the generated world",
    )
    parser.add_argument(
        "--ablations",
        nargs="*",
        default=[],
        choices=ABLATIONS,
        help="further stage-2 variants, each a step of its own",
    )
    parser.add_argument(
        "--results-md",
        type=Path,
        default=BENCH.results_md,
        help=f"results document to write (default {BENCH.results_md})",
    )


def run(args: argparse.Namespace) -> int:
    cfg = replace(
        pipeline_config(args, BENCH),
        scans=args.scans,
        ablations=tuple(args.ablations),
        results_md=args.results_md,
    )
    run_pipeline(cfg)
    return 0
