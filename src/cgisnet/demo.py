"""`cgisnet demo`: the whole pipeline on a small generated world, one command, minutes on a CPU.

The steps are `cgisnet.pipeline`'s: world, build, stage 1, stage 2 for CGiS-Net (and w/o semantics
when asked), evaluation on the test split with a histogram and random descriptors, report. `DEMO`
is the demo's preset of `PipelineConfig`; each flag below overrides one of its fields.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from cgisnet.pipeline import PipelineConfig, run_pipeline

DEMO = PipelineConfig(
    out=Path("demo"), title="demo", no_semantics_preset=None, point_baselines=("pointnetvlad:demo",)
)
"""The demo: 10 scenes × 3 scans, the `demo` presets of both stages, CGiS-Net against SIFT + BoW
(the `demo` vocabulary), PointNetVLAD (`demo` preset, on the builder's 4,096-point clouds cut to
256), the histogram and random descriptors (≤ 15 minutes on 2 cores). The w/o-semantics
ablation is `--no-semantics-preset demo_no_semantics` (+1.5 min); `cgisnet bench` runs it at
scale."""


def add_pipeline_arguments(parser: argparse.ArgumentParser, d: PipelineConfig) -> None:
    """The flags shared by `cgisnet demo` and `cgisnet bench`, defaulting to `d`'s fields."""
    parser.add_argument("--out", type=Path, default=d.out, help=f"output folder (default {d.out})")
    parser.add_argument("--scenes", type=int, default=d.scenes, help="synthetic scenes")
    parser.add_argument("--scans-per-scene", type=int, default=d.scans_per_scene)
    parser.add_argument("--seed", type=int, default=d.seed, help="seed of the synthetic world")
    parser.add_argument("--workers", type=int, default=d.workers)
    parser.add_argument("--crop", choices=("official", "visible"), default=d.crop)
    parser.add_argument("--device", default=d.device, help="auto, cpu or cuda[:i]")
    parser.add_argument("--stage1-preset", default=d.stage1_preset)
    parser.add_argument("--stage2-preset", default=d.stage2_preset)
    parser.add_argument(
        "--no-semantics-preset",
        default=d.no_semantics_preset,
        help="stage-2 preset of the w/o-semantics variant ('none' to skip)",
    )
    parser.add_argument(
        "--sift-bow-preset",
        default=d.sift_bow_preset,
        help="vocabulary preset of the SIFT + BoW baseline ('none' to skip)",
    )
    parser.add_argument(
        "--point-baselines",
        nargs="*",
        default=list(d.point_baselines),
        metavar="METHOD:PRESET",
        help="point-cloud baselines to train and evaluate too, as METHOD:PRESET of train-point "
        f"(default: {' '.join(d.point_baselines) or 'none'}; the flag alone: none)",
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_pipeline_arguments(parser, DEMO)


def pipeline_config(args: argparse.Namespace, base: PipelineConfig) -> PipelineConfig:
    """`base` with the flags' values."""
    names = (
        "out",
        "scenes",
        "scans_per_scene",
        "seed",
        "workers",
        "crop",
        "device",
        "stage1_preset",
        "stage2_preset",
        "no_semantics_preset",
        "sift_bow_preset",
    )
    values = {n: getattr(args, n) for n in names}
    for optional in ("no_semantics_preset", "sift_bow_preset"):
        if str(values[optional]).lower() == "none":
            values[optional] = None
    values["point_baselines"] = tuple(args.point_baselines)
    return replace(base, **values)


def run(args: argparse.Namespace) -> int:
    run_pipeline(pipeline_config(args, DEMO))
    return 0
