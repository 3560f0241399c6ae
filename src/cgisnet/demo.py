"""`cgisnet demo`: the whole pipeline on a generated world, one command.

Every step is a real `cgisnet` command (the same a user runs) and idempotent, so a second run
reuses what the first made:

1. `synth`               a synthetic world in ScanNet's layout (train / val / test scenes)
2. `build`               ScanNetPR from it (keyframes, crops, tuples, evaluation ground truth)
3. `train-segmentation`  stage 1, the KPConv encoder-decoder (small CPU preset)
4. `train-place`         stage 2, CGiS-Net's head on the frozen encoder (demo preset), and the
                         "w/o semantics" variant (encoder trained by the place loss alone)
5. `evaluate`            the paper's protocol on the test scenes for CGiS-Net, w/o semantics, and
                         two references that need no learning: random descriptors, a histogram
6. `report`              Table I, Recall@K plot, top-1 retrieval figure, HTML browser
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from dataclasses import dataclass, fields
from pathlib import Path

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DemoConfig:
    """What the demo runs; the defaults finish on 2 CPU cores in minutes."""

    out: Path = Path("demo")
    """Folder for everything the demo writes."""
    scenes: int = 10
    """Synthetic scenes (split by scene into train / val / test: test scenes are never trained on)."""
    scans_per_scene: int = 3
    """Scans per scene (rescans with moved furniture, other lighting, another trajectory)."""
    seed: int = 0
    """Seed of the world."""
    workers: int = 2
    """Processes for world generation and the build."""
    crop: str = "official"
    """Crop recipe of the build ("official" or "visible")."""
    device: str = "auto"
    """Training / inference device."""
    stage1_preset: str = "small"
    """Stage-1 preset (`cgisnet train-segmentation --preset`)."""
    stage2_preset: str = "demo"
    """Stage-2 preset of CGiS-Net (`cgisnet train-place --preset`)."""
    no_semantics_preset: str | None = "demo_no_semantics"
    """Stage-2 preset of the w/o-semantics variant; None skips it."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    d = DemoConfig()
    parser.add_argument("--out", type=Path, default=d.out, help=f"output folder (default {d.out})")
    parser.add_argument("--scenes", type=int, default=d.scenes, help="synthetic scenes")
    parser.add_argument("--scans-per-scene", type=int, default=d.scans_per_scene)
    parser.add_argument("--seed", type=int, default=d.seed)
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


def run(args: argparse.Namespace) -> int:
    values = {f.name: getattr(args, f.name) for f in fields(DemoConfig)}
    if str(values["no_semantics_preset"]).lower() == "none":
        values["no_semantics_preset"] = None
    return run_demo(DemoConfig(**values))


def _step(number: int, total: int, title: str, argv: list[str]) -> None:
    from cgisnet.cli import main

    log.info("demo %d/%d: %s: cgisnet %s", number, total, title, " ".join(argv))
    start = time.perf_counter()
    code = main(argv)
    if code != 0:
        raise SystemExit(f"demo: step {number} ({title}) failed with exit code {code}")
    log.info("demo %d/%d: %s done in %.0f s", number, total, title, time.perf_counter() - start)


def run_demo(cfg: DemoConfig) -> int:
    """Run every step; prints the table and the paths of the figures at the end."""
    out = cfg.out
    world, build, runs, results = out / "world", out / "scannetpr", out / "runs", out / "results"
    report = out / "report"
    dev = ["--device", cfg.device]
    start = time.perf_counter()
    total = 6
    _step(1, total, "synthetic world", [
        "synth", "--out", str(world), "--scenes", str(cfg.scenes),
        "--scans-per-scene", str(cfg.scans_per_scene), "--seed", str(cfg.seed),
        "--workers", str(cfg.workers),
    ])  # fmt: skip
    _step(2, total, "ScanNetPR build", [
        "build", "--scans", str(world), "--out", str(build), "--crop", cfg.crop,
        "--workers", str(cfg.workers),
    ])  # fmt: skip
    stage1 = runs / "stage1"
    _step(3, total, "stage 1 (segmentation)", [
        "train-segmentation", "--dataset", str(build), "--out", str(stage1),
        "--preset", cfg.stage1_preset, *dev,
    ])  # fmt: skip
    _step(4, total, "stage 2 (CGiS-Net)", [
        "train-place", "--dataset", str(build), "--out", str(runs / "cgisnet"),
        "--preset", cfg.stage2_preset, "--stage1", str(stage1 / "best.pt"), *dev,
    ])  # fmt: skip
    methods = {"cgisnet": str(runs / "cgisnet" / "best.pt")}
    if cfg.no_semantics_preset:
        _step(4, total, "stage 2 (w/o semantics)", [
            "train-place", "--dataset", str(build), "--out", str(runs / "no_semantics"),
            "--preset", cfg.no_semantics_preset, *dev,
        ])  # fmt: skip
        methods["no_semantics"] = str(runs / "no_semantics" / "best.pt")
    methods.update({"histogram": "histogram", "random": "random"})
    for name, spec in methods.items():
        _step(5, total, f"evaluate {name}", [
            "evaluate", "--dataset", str(build), "--split", "test", "--method", spec,
            "--out", str(results / f"{name}.json"), *dev,
        ])  # fmt: skip
    _step(6, total, "report", [
        "report", *[str(results / f"{n}.json") for n in methods], "--out", str(report),
    ])  # fmt: skip
    recalls = {n: json.loads((results / f"{n}.json").read_text())["recall_at_k"] for n in methods}
    log.info(
        "demo: done in %.0f s. Test Recall@1: %s. Table: %s, figures: %s",
        time.perf_counter() - start,
        ", ".join(f"{n} {100 * r['1']:.1f}%" for n, r in recalls.items()),
        report / "report.md",
        ", ".join(str(p) for p in sorted(report.rglob("*.png")) if "thumbs" not in p.parts),
    )
    print((report / "report.md").read_text())
    return 0
