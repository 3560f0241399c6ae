"""`cgisnet demo`: the whole pipeline on a generated world, one command.

Steps (each idempotent, so a second run reuses what the first made):
1. generate a synthetic world in ScanNet's layout (train / val / test scenes) — `synth/`
2. build ScanNetPR from it — `build/`
Later steps (training, evaluation, report) join here as they land.
"""

from __future__ import annotations

import argparse
import logging
import time
from dataclasses import dataclass, replace
from pathlib import Path

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DemoConfig:
    """What the demo runs; the defaults finish on 2 CPU cores in minutes."""

    out: Path = Path("demo")
    """Folder for everything the demo writes."""
    scenes: int = 10
    """Synthetic scenes (split by scene into train / val / test)."""
    scans_per_scene: int = 3
    """Scans per scene (rescans with moved furniture, other lighting, another trajectory)."""
    seed: int = 0
    """Seed of the world (and of training)."""
    workers: int = 2
    """Processes for world generation and the build."""
    crop: str = "official"
    """Crop recipe of the build ("official" or "visible")."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    d = DemoConfig()
    parser.add_argument("--out", type=Path, default=d.out, help=f"output folder (default {d.out})")
    parser.add_argument("--scenes", type=int, default=d.scenes, help="synthetic scenes")
    parser.add_argument("--scans-per-scene", type=int, default=d.scans_per_scene)
    parser.add_argument("--seed", type=int, default=d.seed)
    parser.add_argument("--workers", type=int, default=d.workers)
    parser.add_argument("--crop", choices=("official", "visible"), default=d.crop)


def run(args: argparse.Namespace) -> int:
    cfg = DemoConfig(
        out=args.out,
        scenes=args.scenes,
        scans_per_scene=args.scans_per_scene,
        seed=args.seed,
        workers=args.workers,
        crop=args.crop,
    )
    run_demo(cfg)
    return 0


def run_demo(cfg: DemoConfig) -> dict[str, Path]:
    """Run every step that exists; returns the paths of what it made."""
    from cgisnet.build.cli import format_summary
    from cgisnet.build.config import BuildConfig
    from cgisnet.build.pipeline import run_build
    from cgisnet.synth.config import SynthConfig
    from cgisnet.synth.world import generate_world

    start = time.perf_counter()
    world_dir, build_dir = cfg.out / "world", cfg.out / "scannetpr"

    log.info("demo 1/2: synthetic world -> %s", world_dir)
    synth_cfg = replace(
        SynthConfig(),
        scenes=cfg.scenes,
        scans_per_scene=cfg.scans_per_scene,
        seed=cfg.seed,
        workers=cfg.workers,
    )
    generate_world(synth_cfg, world_dir)

    log.info("demo 2/2: ScanNetPR build -> %s", build_dir)
    report = run_build(world_dir, build_dir, BuildConfig(crop=cfg.crop), workers=cfg.workers)
    log.info("%s", format_summary(report, build_dir))

    elapsed = time.perf_counter() - start
    log.info(
        "demo: done in %.0f s (world %s, dataset %s). Training and evaluation steps are not "
        "part of the demo yet.",
        elapsed,
        world_dir,
        build_dir / "manifest.json",
    )
    return {"world": world_dir, "dataset": build_dir}
