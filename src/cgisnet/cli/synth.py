"""`cgisnet synth`: generate a synthetic indoor world in ScanNet's layout.

    cgisnet synth --out world --set scenes=10 --set scans_per_scene=3 --set seed=0
    cgisnet synth --out world --set format=sens --set workers=2

Every field of `SynthConfig` (scenes, scans, seed, image sizes, sensor noise, format, workers)
can be changed with `--set` (`--help-config` lists them).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from cgisnet.cli.options import add_config_arguments, config_from_args
from cgisnet.synth.config import SynthConfig
from cgisnet.synth.presets import PRESETS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, required=True, help="output folder (ScanNet-like root)")
    parser.add_argument(
        "--overwrite", action="store_true", help="regenerate scans that are already finished"
    )
    add_config_arguments(parser, PRESETS, "default")


def run(args: argparse.Namespace) -> int:
    from cgisnet.synth.world import generate_world

    generate_world(config_from_args(args, SynthConfig, PRESETS), args.out, overwrite=args.overwrite)
    return 0
