"""`cgisnet demo`: the whole pipeline on a generated world, one command.

Every step calls the library function behind a `cgisnet` command (the same a user runs, with the
same presets) and is idempotent, so a second run reuses what the first made:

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
import logging
import time
from dataclasses import dataclass, fields
from pathlib import Path

from cgisnet.io.errors import ConfigError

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


def _preset(presets: dict, name: str, what: str):
    if name not in presets:
        raise ConfigError(
            f"unknown {what} preset {name!r}; choose from {', '.join(sorted(presets))}"
        )
    return presets[name]


def run(args: argparse.Namespace) -> int:
    values = {f.name: getattr(args, f.name) for f in fields(DemoConfig)}
    if str(values["no_semantics_preset"]).lower() == "none":
        values["no_semantics_preset"] = None
    return run_demo(DemoConfig(**values))


class _Step:
    """Numbered, timed steps with one log line each."""

    def __init__(self, total: int) -> None:
        self.total, self.number = total, 0

    def __call__(self, title: str):
        self.number += 1
        log.info("demo %d/%d: %s", self.number, self.total, title)
        return _Timer(f"demo {self.number}/{self.total}: {title}")


class _Timer:
    def __init__(self, label: str) -> None:
        self.label = label

    def __enter__(self) -> None:
        self.start = time.perf_counter()

    def __exit__(self, *exc) -> None:
        if exc[0] is None:
            log.info("%s done in %.0f s", self.label, time.perf_counter() - self.start)


def run_demo(cfg: DemoConfig) -> int:
    """Run every step; prints the table and the paths of the figures at the end."""
    from cgisnet.report.cli import write_report
    from cgisnet.retrieval.describer import is_checkpoint_spec, load_describer
    from cgisnet.retrieval.evaluate import evaluate_split
    from cgisnet.retrieval.results import read_results
    from cgisnet.scannetpr.cli import PRESETS as BUILD_PRESETS
    from cgisnet.scannetpr.cli import format_summary
    from cgisnet.scannetpr.pipeline import run_build
    from cgisnet.synth.config import SynthConfig
    from cgisnet.synth.world import generate_world
    from cgisnet.train.place import train_place
    from cgisnet.train.presets_place import PRESETS as PLACE_PRESETS
    from cgisnet.train.presets_segmentation import PRESETS as SEGMENTATION_PRESETS
    from cgisnet.train.segmentation import train_segmentation

    out = cfg.out
    world, build, runs, results = out / "world", out / "scannetpr", out / "runs", out / "results"
    start = time.perf_counter()
    step = _Step(6 + bool(cfg.no_semantics_preset))
    with step("synthetic world"):
        synth = SynthConfig(scenes=cfg.scenes, scans_per_scene=cfg.scans_per_scene,
                            seed=cfg.seed, workers=cfg.workers)  # fmt: skip
        generate_world(synth, world)
    with step("ScanNetPR build"):
        report = run_build(world, build, BUILD_PRESETS[cfg.crop], workers=cfg.workers)
        log.info("%s", format_summary(report, build))
    stage1 = runs / "stage1"
    with step("stage 1 (segmentation)"):
        seg = _preset(SEGMENTATION_PRESETS, cfg.stage1_preset, "stage-1")
        train_segmentation(build, stage1, seg, cfg.device)
    with step("stage 2 (CGiS-Net)"):
        place = _preset(PLACE_PRESETS, cfg.stage2_preset, "stage-2")
        train_place(build, runs / "cgisnet", place, stage1 / "best.pt", cfg.device)
    methods = {"cgisnet": str(runs / "cgisnet" / "best.pt")}
    if cfg.no_semantics_preset:
        with step("stage 2 (w/o semantics)"):
            place = _preset(PLACE_PRESETS, cfg.no_semantics_preset, "stage-2")
            train_place(build, runs / "no_semantics", place, None, cfg.device)
        methods["no_semantics"] = str(runs / "no_semantics" / "best.pt")
    methods.update({"histogram": "histogram", "random": "random"})
    with step("evaluation on the test split"):
        for name, spec in methods.items():
            evaluate_split(
                build, "test", load_describer(spec, cfg.device), results / f"{name}.json",
                config={"method_spec": spec}, checkpoint=spec if is_checkpoint_spec(spec) else None,
            )  # fmt: skip
    with step("report"):
        report_md = write_report([results / f"{n}.json" for n in methods], out / "report")
    recalls = {n: read_results(results / f"{n}.json")["recall_at_k"] for n in methods}
    log.info(
        "demo: done in %.0f s. Test Recall@1: %s. Table: %s, figures: %s",
        time.perf_counter() - start,
        ", ".join(f"{n} {100 * r['1']:.1f}%" for n, r in recalls.items()),
        report_md,
        ", ".join(
            str(p) for p in sorted(report_md.parent.rglob("*.png")) if "thumbs" not in p.parts
        ),
    )
    print(report_md.read_text())
    return 0
