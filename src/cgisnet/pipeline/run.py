"""`run_pipeline`: every step of a pipeline run in turn, each idempotent."""

from __future__ import annotations

import logging
import time
from dataclasses import replace
from pathlib import Path

from cgisnet.io.errors import ConfigError
from cgisnet.io.manifest import Manifest
from cgisnet.methods.evaluation import evaluate_method
from cgisnet.methods.registry import get_method
from cgisnet.pipeline.config import PipelineConfig
from cgisnet.pipeline.steps import Steps, cpu_seconds
from cgisnet.pipeline.training import (
    baseline_inputs,
    baseline_runs,
    stage2_runs,
    train_baselines,
    train_cgisnet,
)
from cgisnet.report.results_doc import write_results_doc
from cgisnet.report.write import write_report
from cgisnet.retrieval.results import read_results
from cgisnet.scannet.splits import scene_id_of
from cgisnet.scannetpr.pipeline import discover, run_build
from cgisnet.scannetpr.summary import format_summary
from cgisnet.synth.world import generate_world

log = logging.getLogger(__name__)


def run_pipeline(cfg: PipelineConfig, out: Path, scans: Path | None = None) -> dict:
    """Run every step into `out` (on the ScanNet-layout folder `scans`, or a generated world);
    returns {"results": {split: {method: path}}, "seconds": {step: s}, "cpu_seconds": {step: s},
    "report": path}."""
    out = Path(out)
    runs, baselines = stage2_runs(cfg), baseline_runs(cfg)
    for name in baselines:  # a missing optional package: before an hour of training, not after
        check = get_method(name).check_available
        if check is not None:
            check()
    world = scans if scans is not None else out / "world"
    build = out / "scannetpr"
    steps = Steps(
        cfg.title,
        5 + len(runs) + len(cfg.splits) + bool(cfg.results_md) + len(baselines),
    )
    start, start_cpu = time.perf_counter(), cpu_seconds()
    with steps("synthetic world" if scans is None else f"scans from {scans}"):
        if scans is None:
            generate_world(replace(cfg.world, workers=cfg.workers), world)
        elif not scans.is_dir():
            raise ConfigError(f"--scans {scans}: not a folder")
    with steps("ScanNetPR build"):
        # The point baselines' clouds only when a method of the run reads them: each kind adds
        # ~20 % to the per-scan step. `cgisnet build` makes both by default.
        kinds = baseline_inputs(baselines)
        build_cfg = replace(
            cfg.build, points4096="points4096" in kinds, points8192="points8192" in kinds
        )
        selected, split_of = train_subset(world, cfg.train_rooms)
        report = run_build(
            world,
            build,
            build_cfg,
            selected_splits=selected,
            split_of=split_of,
            workers=cfg.workers,
        )
        log.info("%s", format_summary(report, build))
    checkpoints = train_cgisnet(cfg, out, build, runs, steps)
    trained = train_baselines(cfg, out, build, baselines, steps)
    methods = {**trained, **checkpoints, **{name: name for name in cfg.references}}
    results = _evaluate(cfg, out, build, methods, steps)
    with steps("report"):
        report_md = write_report(list(results[cfg.splits[0]].values()), out / "report", cfg.report)
    if cfg.results_md is not None:
        with steps("results document"):
            write_results_doc(
                cfg.results_md,
                results,
                {m: out / "runs" / m for m in runs},
                dict(steps.seconds),
                _about(cfg, runs, baselines, build, scans),
            )
    _summary(cfg, results, report_md, time.perf_counter() - start, cpu_seconds() - start_cpu)
    return {
        "results": results,
        "seconds": steps.seconds,
        "cpu_seconds": steps.cpu_seconds,
        "report": report_md,
    }


UNUSED_SPLIT = "unused"
"""Where `train_rooms` puts the train rooms it leaves out (a split the build does not build)."""


def train_subset(world: Path, rooms: int | None) -> tuple[list[str] | None, dict[str, str]]:
    """(splits to build, scan → split overrides) that keep the first `rooms` train scenes of
    `world` (all when None); a world with fewer train rooms is a ConfigError."""
    if rooms is None:
        return None, {}
    _, splits, _ = discover(world)
    train = sorted(splits.get("train", []))
    scenes = sorted({scene_id_of(s) for s in train})
    if len(scenes) < rooms:
        raise ConfigError(f"train_rooms {rooms}: {world} has {len(scenes)} train rooms")
    kept = set(scenes[:rooms])
    left_out = {s: UNUSED_SPLIT for s in train if scene_id_of(s) not in kept}
    return [s for s in ("train", "val", "test") if s in splits], left_out


def _evaluate(
    cfg: PipelineConfig, out: Path, build: Path, methods: dict[str, str], steps: Steps
) -> dict[str, dict[str, Path]]:
    """Every method on every split of `cfg.splits`; split -> method -> results.json."""
    results: dict[str, dict[str, Path]] = {}
    folder = out / "results"
    for split in cfg.splits:
        with steps(f"evaluation on the {split} split"):
            for name, spec in methods.items():
                path = folder / (f"{name}.json" if split == "test" else f"{split}/{name}.json")
                evaluate_method(build, split, spec, path, device=cfg.device)
                results.setdefault(split, {})[name] = path
    return results


def _about(
    cfg: PipelineConfig,
    runs: dict[str, str],
    baselines: dict[str, str],
    build: Path,
    scans: Path | None,
) -> list[str]:
    """The results document's description of the run."""
    manifest = Manifest.read(build)
    w = cfg.world
    world = (
        f"the ScanNet-layout folder `{scans}`"
        if scans is not None
        else f"a generated world of {w.scenes} scenes × {w.scans_per_scene} scans (seed {w.seed})"
    )
    sizes = ", ".join(
        f"{split} {len(manifest.split_keyframes(split))}" for split in ("train", "val", "test")
    )
    trained = "".join(f" {m}: preset `{p}`." for m, p in baselines.items())
    return [
        f"- Data: {world}; keyframes per split: {sizes}.",
        f"- Stage 1: preset `{cfg.stage1_preset}`. Stage 2: "
        + ", ".join(f"{m} `{p}`" for m, p in runs.items())
        + " (`cgisnet train-place --preset`)."
        + trained,
        f"- Device: {cfg.device}. Splits evaluated: {', '.join(cfg.splits)}.",
    ]


def _summary(
    cfg: PipelineConfig, results: dict, report_md: Path, seconds: float, cpu: float
) -> None:
    first = cfg.splits[0]
    recalls = {n: read_results(p)["recall_at_k"] for n, p in results[first].items()}
    figures = [str(p) for p in sorted(report_md.parent.rglob("*.png")) if "thumbs" not in p.parts]
    log.info(
        "%s: done in %.0f s (CPU %.0f s). %s Recall@1: %s. Table: %s, figures: %s",
        cfg.title,
        seconds,
        cpu,
        first.capitalize(),
        ", ".join(f"{n} {100 * r['1']:.1f}%" for n, r in recalls.items()),
        report_md,
        ", ".join(figures),
    )
    if cfg.results_md is not None:
        log.info("%s: results document %s", cfg.title, cfg.results_md)
    print(report_md.read_text())
