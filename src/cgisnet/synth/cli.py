"""`cgisnet synth`: generate a synthetic indoor world in ScanNet's layout."""

from __future__ import annotations

import argparse
import dataclasses
import logging

from cgisnet.io.errors import ConfigError
from cgisnet.synth.config import FORMATS, SynthConfig, parse_size
from cgisnet.synth.world import generate_world

log = logging.getLogger(__name__)


def _size(text: str) -> tuple[int, int]:
    try:
        return parse_size(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from e


def add_arguments(parser: argparse.ArgumentParser) -> None:
    d = SynthConfig()
    parser.add_argument("--out", required=True, help="output folder (the ScanNet-like root)")
    parser.add_argument("--scenes", type=int, default=d.scenes, help="number of scenes (rooms)")
    parser.add_argument(
        "--scans-per-scene",
        type=int,
        default=d.scans_per_scene,
        help="most scans of a train room (rescans differ); val and test: --scans-per-eval-scene",
    )
    parser.add_argument(
        "--train-scans-mean",
        type=float,
        default=d.train_scans_mean,
        help="mean scans per train room (ScanNet's: 2.1), at most --scans-per-scene",
    )
    parser.add_argument(
        "--scans-per-eval-scene",
        type=int,
        default=d.scans_per_eval_scene,
        help="scans of each val / test room (1: ScanNetPR's; more: rescans, another protocol)",
    )
    parser.add_argument(
        "--scan-length-spread",
        type=float,
        default=d.scan_length_spread,
        help="sigma of the log-normal spread of scan lengths around --frames-per-scan (0: none)",
    )
    parser.add_argument("--seed", type=int, default=d.seed, help="seed of everything")
    parser.add_argument(
        "--format",
        choices=FORMATS,
        default=d.format,
        help="frames as SensReader export, .sens, or both",
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=d.workers,
        help="parallel processes (output does not depend on it)",
    )
    parser.add_argument(
        "--overwrite", action="store_true", help="regenerate scans that are already finished"
    )
    parser.add_argument(
        "--depth-size",
        type=_size,
        default=(d.depth_width, d.depth_height),
        metavar="WxH",
        help="depth image size",
    )
    parser.add_argument(
        "--color-size",
        type=_size,
        default=(d.color_width, d.color_height),
        metavar="WxH",
        help="colour image size",
    )
    parser.add_argument(
        "--frames-per-scan",
        type=int,
        default=d.frames_per_scan,
        help="nominal frames per scan at 30 fps",
    )
    parser.add_argument(
        "--frame-skip", type=int, default=d.export_frame_skip, help="export every n-th frame"
    )
    parser.add_argument(
        "--mesh-spacing",
        type=float,
        default=d.mesh_spacing_m,
        metavar="M",
        help="vertex spacing of _vh_clean.ply, metres",
    )
    parser.add_argument(
        "--room-types", nargs="+", default=list(d.room_types), help="room types to draw from"
    )
    parser.add_argument(
        "--invalid-pose-fraction",
        type=float,
        default=d.invalid_pose_fraction,
        help="fraction of frames with -inf poses",
    )


def config_from_args(args: argparse.Namespace) -> SynthConfig:
    return dataclasses.replace(
        SynthConfig(),
        scenes=args.scenes,
        scans_per_scene=args.scans_per_scene,
        train_scans_mean=args.train_scans_mean,
        scans_per_eval_scene=args.scans_per_eval_scene,
        scan_length_spread=args.scan_length_spread,
        seed=args.seed,
        format=args.format,
        workers=args.workers,
        depth_width=args.depth_size[0],
        depth_height=args.depth_size[1],
        color_width=args.color_size[0],
        color_height=args.color_size[1],
        frames_per_scan=args.frames_per_scan,
        export_frame_skip=args.frame_skip,
        mesh_spacing_m=args.mesh_spacing,
        room_types=tuple(args.room_types),
        invalid_pose_fraction=args.invalid_pose_fraction,
    )


def run(args: argparse.Namespace) -> int:
    try:
        cfg = config_from_args(args)
    except ValueError as e:  # the config's own checks
        raise ConfigError(str(e)) from None
    generate_world(cfg, args.out, overwrite=args.overwrite)
    return 0
