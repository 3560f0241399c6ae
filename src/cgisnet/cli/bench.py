"""`cgisnet bench`: the pipeline at a scale that can answer "does CGiS-Net learn?" on 2 CPU cores.

    cgisnet bench --out bench                      # 40 rooms (24 / 6 / 10); writes docs/bench.md
    cgisnet bench --out bench --scans DIR          # any ScanNet-layout folder instead of the world
    cgisnet bench --out bench \\
        --set 'ablations=["bench_no_colour", "bench_no_geometry", "bench_fixed_density"]'

The `bench` preset of `PipelineConfig` (`cgisnet.pipeline.config.BENCH`): a bigger world than the
demo's, stage 1 and stage 2 trained long enough to converge, every method evaluated on the test,
train and val splits, and the results document written (recalls per split, learning curves, the
failure breakdown). Every step is idempotent, so a killed bench started again resumes.
"""

from __future__ import annotations

import argparse

from cgisnet.cli.pipeline_options import add_pipeline_arguments, run_pipeline_command


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_pipeline_arguments(parser, "bench")


def run(args: argparse.Namespace) -> int:
    return run_pipeline_command(args)
