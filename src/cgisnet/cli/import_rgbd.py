"""`cgisnet import-rgbd SRC --out DIR`: a posed RGB-D sequence → a ScanNet-layout scan.

    cgisnet import-rgbd path/to/sequence --out my_scans
    cgisnet import-rgbd seq --out my_scans --set layout=tum --set fusion.voxel_m=0.03

Every field of `ImportConfig` (layout, scan id, frame step, intrinsics, fusion) can be changed
with `--set` (`--help-config` lists them).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from cgisnet.cli.options import add_config_arguments, config_from_args
from cgisnet.rgbd.config import PRESETS, ImportConfig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("source", type=Path, metavar="SRC", help="folder holding the sequence")
    parser.add_argument("--out", type=Path, required=True, help="folder that receives <scan_id>/")
    parser.add_argument("--overwrite", action="store_true", help="redo a finished import")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_config_arguments(parser, PRESETS, "default")


def run(args: argparse.Namespace) -> int:
    from cgisnet.rgbd.importer import import_rgbd

    cfg = config_from_args(args, ImportConfig, PRESETS)
    # logs its one-line summary
    import_rgbd(args.source, args.out, cfg, overwrite=args.overwrite, progress=not args.no_progress)
    return 0
