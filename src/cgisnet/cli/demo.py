"""`cgisnet demo`: the whole pipeline on a small generated world, one command, minutes on a CPU.

    cgisnet demo                                   # into ./demo
    cgisnet demo --out DIR --set no_semantics_preset=demo_no_semantics
    cgisnet demo --set 'baselines=["minkloc3d:demo", "sift_bow:demo"]' --set world.seed=1

The steps are `cgisnet.pipeline`'s (world, build, both stages, the baselines, evaluation,
report); the run is the `demo` preset of `PipelineConfig`, whose every field can be changed
with `--set` (`--help-config` lists them).
"""

from __future__ import annotations

import argparse

from cgisnet.cli.pipeline_options import add_pipeline_arguments, run_pipeline_command


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_pipeline_arguments(parser, "demo")


def run(args: argparse.Namespace) -> int:
    return run_pipeline_command(args)
