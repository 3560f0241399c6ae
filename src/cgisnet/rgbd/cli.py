"""`cgisnet import-rgbd SRC --out DIR`: a posed RGB-D sequence → a ScanNet-layout scan."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from cgisnet.io.errors import ConfigError
from cgisnet.rgbd.config import ImportConfig
from cgisnet.rgbd.fusion import FusionConfig
from cgisnet.rgbd.layouts import LAYOUTS

log = logging.getLogger(__name__)
_FUSION = FusionConfig()


def _intrinsics(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"not numbers: {text!r}") from exc
    if len(values) not in (4, 6):
        raise argparse.ArgumentTypeError("expected fx,fy,cx,cy or fx,fy,cx,cy,width,height")
    return values


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("source", type=Path, metavar="SRC", help="folder holding the sequence")
    parser.add_argument("--out", type=Path, required=True, help="folder that receives <scan_id>/")
    parser.add_argument(
        "--layout",
        choices=("auto", *LAYOUTS),
        default="auto",
        help="source layout (default: detect)",
    )
    parser.add_argument("--scan-id", help="output scan name (default: <SRC folder name>_00)")
    parser.add_argument(
        "--frame-step", type=int, default=1, help="import every n-th frame (default: %(default)s)"
    )
    parser.add_argument(
        "--voxel-m",
        type=float,
        default=_FUSION.voxel_m,
        help="fusion voxel size, metres (default: %(default)s)",
    )
    parser.add_argument(
        "--coarse-voxel-m",
        type=float,
        default=_FUSION.coarse_voxel_m,
        help="grid of the low-resolution _vh_clean_2.ply, metres (default: %(default)s)",
    )
    parser.add_argument(
        "--min-views",
        type=int,
        default=_FUSION.min_views,
        help="keep voxels seen by at least this many frames (default: %(default)s)",
    )
    parser.add_argument(
        "--max-depth-m",
        type=float,
        default=_FUSION.max_depth_m,
        help="ignore depth beyond this, metres (default: %(default)s)",
    )
    parser.add_argument(
        "--pixel-stride",
        type=int,
        default=_FUSION.pixel_stride,
        help="fuse every n-th depth pixel (default: %(default)s)",
    )
    parser.add_argument(
        "--intrinsics",
        type=_intrinsics,
        help="fx,fy,cx,cy[,width,height] for both cameras (overrides the layout's)",
    )
    parser.add_argument(
        "--tum-max-dt-s",
        type=float,
        default=ImportConfig.tum_max_dt_s,
        help="TUM: colour/depth/pose association tolerance, seconds (default: %(default)s)",
    )
    parser.add_argument("--overwrite", action="store_true", help="redo a finished import")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def config_from_args(args: argparse.Namespace) -> ImportConfig:
    fusion = FusionConfig(
        voxel_m=args.voxel_m,
        coarse_voxel_m=args.coarse_voxel_m,
        min_views=args.min_views,
        max_depth_m=args.max_depth_m,
        pixel_stride=args.pixel_stride,
    )
    return ImportConfig(
        layout=args.layout,
        scan_id=args.scan_id,
        frame_step=args.frame_step,
        intrinsics=args.intrinsics,
        tum_max_dt_s=args.tum_max_dt_s,
        overwrite=args.overwrite,
        progress=not args.no_progress,
        fusion=fusion,
    )


def run(args: argparse.Namespace) -> int:
    from cgisnet.rgbd.importer import import_rgbd

    try:
        config = config_from_args(args)
    except ValueError as exc:  # the config's own checks
        raise ConfigError(str(exc)) from None
    import_rgbd(args.source, args.out, config)  # logs its one-line summary
    return 0
