"""The whole pipeline as numbered, idempotent steps: what `cgisnet demo` and `cgisnet bench` run.

Every step calls the library function behind a `cgisnet` command (the same a user runs, with the
same presets) and skips or resumes what a previous run finished, so a run killed half-way and
started again completes the job with the same result:

1. `synth`               a synthetic world in ScanNet's layout, unless `scans` names a ScanNet-layout
                         folder of the user's (then that folder is used as it is)
2. `build`               ScanNetPR from it (keyframes, crops, tuples, evaluation ground truth)
3. `train-segmentation`  stage 1 (and a second stage 1 without colour when an ablation needs one)
4. `train-place`         stage 2: CGiS-Net, "w/o semantics" and any ablation presets
5. `train-bow`           the SIFT + BoW baseline's vocabulary, learnt on the train split's images
   `train-point`         the point-cloud baselines of `point_baselines` (e.g. PointNetVLAD)
6. `evaluate`            the paper's protocol on each split in `splits` for every method, the
                         baselines and two references that need no learning (a histogram,
                         random descriptors)
7. `report`              Table I, Recall@K plot, top-1 figure, HTML browser (test split)
8. results document      with `results_md`: recalls on every split, learning curves, failures
"""

from __future__ import annotations

import logging
import resource
import time
from dataclasses import dataclass, replace
from pathlib import Path

from cgisnet.io.errors import ConfigError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PipelineConfig:
    """What a pipeline run makes; `cgisnet demo` and `cgisnet bench` are two presets of it."""

    out: Path = Path("demo")
    """Folder for everything the run writes."""
    scans: Path | None = None
    """A ScanNet-layout folder (scans/<scene>_<nn>/ with the exported files or .sens, and
    Tasks/Benchmark split lists) to use instead of generating a world."""
    scenes: int = 10
    """Synthetic scenes (split by scene into train / val / test); unused with `scans`."""
    scans_per_scene: int = 3
    """Scans per synthetic scene (rescans: moved furniture, other lighting and trajectory)."""
    seed: int = 0
    """Seed of the synthetic world."""
    workers: int = 2
    """Processes for world generation and the build."""
    crop: str = "official"
    """Crop recipe of the build ("official" or "visible")."""
    device: str = "auto"
    """Training / inference device."""
    stage1_preset: str = "demo"
    """Stage-1 preset (`cgisnet train-segmentation --preset`)."""
    stage2_preset: str = "demo"
    """Stage-2 preset of CGiS-Net (`cgisnet train-place --preset`)."""
    no_semantics_preset: str | None = "demo_no_semantics"
    """Stage-2 preset of the w/o-semantics variant; None skips it."""
    sift_bow_preset: str | None = "demo"
    """Vocabulary preset of the SIFT + BoW baseline (`cgisnet train-bow --preset`), learnt on
    the train split's keyframe images; None leaves the baseline out."""
    point_baselines: tuple[str, ...] = ()
    """Point-cloud baselines to train and evaluate, as `method:preset` of `cgisnet train-point`
    (e.g. "pointnetvlad:demo"); the build then also makes the clouds they read."""
    ablations: tuple[str, ...] = ()
    """Further stage-2 presets (e.g. bench_no_colour); one without colour gets a stage 1 trained
    without colour."""
    splits: tuple[str, ...] = ("test",)
    """Splits every method is evaluated on (the report shows the first)."""
    results_md: Path | None = None
    """Where to write the results document (recalls per split, curves, failures); None: none."""
    title: str = "demo"
    """Name of the run in its log lines."""


def cpu_seconds() -> float:
    """CPU time (user + system) of this process and of its finished children (build workers,
    data-loader workers). Beside other load a step's wall time grows, its CPU time barely does."""
    me, children = (resource.getrusage(w) for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN))
    return me.ru_utime + me.ru_stime + children.ru_utime + children.ru_stime


class _Steps:
    """Numbered, timed steps with one log line each; remembers each step's wall and CPU seconds."""

    def __init__(self, title: str, total: int) -> None:
        self.title, self.total, self.number = title, total, 0
        self.seconds: dict[str, float] = {}
        self.cpu_seconds: dict[str, float] = {}

    def __call__(self, name: str):
        self.number += 1
        log.info("%s %d/%d: %s", self.title, self.number, self.total, name)
        return _Timer(self, name)


class _Timer:
    def __init__(self, steps: _Steps, name: str) -> None:
        self.steps, self.name = steps, name

    def __enter__(self) -> None:
        self.start, self.start_cpu = time.perf_counter(), cpu_seconds()

    def __exit__(self, *exc) -> None:
        if exc[0] is None:
            s = self.steps
            s.seconds[self.name] = time.perf_counter() - self.start
            s.cpu_seconds[self.name] = cpu_seconds() - self.start_cpu
            log.info(
                "%s %d/%d: %s done in %.0f s (CPU %.0f s)",
                s.title,
                s.number,
                s.total,
                self.name,
                s.seconds[self.name],
                s.cpu_seconds[self.name],
            )


def _preset(presets: dict, name: str, what: str):
    if name not in presets:
        raise ConfigError(
            f"unknown {what} preset {name!r}; choose from {', '.join(sorted(presets))}"
        )
    return presets[name]


def stage2_runs(cfg: PipelineConfig) -> dict[str, str]:
    """Method name -> stage-2 preset of every trained method of the run."""
    from cgisnet.train.presets_place import PRESETS

    runs = {"cgisnet": cfg.stage2_preset}
    if cfg.no_semantics_preset:
        runs["no_semantics"] = cfg.no_semantics_preset
    for name in cfg.ablations:
        _preset(PRESETS, name, "stage-2")
        runs[name] = name
    for name in runs.values():
        _preset(PRESETS, name, "stage-2")
    return runs


def run_pipeline(cfg: PipelineConfig) -> dict:
    """Run every step; returns {"results": {split: {method: path}}, "seconds": {step: s},
    "cpu_seconds": {step: s}, "report": path}."""
    from cgisnet.scannetpr.cli import PRESETS as BUILD_PRESETS
    from cgisnet.scannetpr.cli import format_summary
    from cgisnet.scannetpr.pipeline import run_build
    from cgisnet.synth.config import SynthConfig
    from cgisnet.synth.world import generate_world

    runs = stage2_runs(cfg)
    if cfg.sift_bow_preset is not None:  # before an hour of training, not after it
        from cgisnet.baselines.vocabulary import opencv

        opencv()
    out = cfg.out
    world = cfg.scans if cfg.scans is not None else out / "world"
    build = out / "scannetpr"
    points = point_runs(cfg)
    steps = _Steps(
        cfg.title,
        5
        + len(runs)
        + len(cfg.splits)
        + bool(cfg.results_md)
        + bool(cfg.sift_bow_preset)
        + len(points),
    )
    start, start_cpu = time.perf_counter(), cpu_seconds()
    with steps("synthetic world" if cfg.scans is None else f"scans from {cfg.scans}"):
        if cfg.scans is None:
            synth = SynthConfig(
                scenes=cfg.scenes,
                scans_per_scene=cfg.scans_per_scene,
                seed=cfg.seed,
                workers=cfg.workers,
            )
            generate_world(synth, world)
        elif not cfg.scans.is_dir():
            raise ConfigError(f"--scans {cfg.scans}: not a folder")
    with steps("ScanNetPR build"):
        # The point baselines' clouds only when a method of the run reads them: each kind adds
        # ~20 % to the per-scan step. `cgisnet build` makes both by default.
        kinds = point_inputs(points)
        build_cfg = replace(
            BUILD_PRESETS[cfg.crop],
            points4096="points4096" in kinds,
            points8192="points8192" in kinds,
        )
        report = run_build(world, build, build_cfg, workers=cfg.workers)
        log.info("%s", format_summary(report, build))
    checkpoints = _train(cfg, build, runs, steps)
    if cfg.sift_bow_preset is not None:
        checkpoints = {**_vocabulary(cfg, build, steps), **checkpoints}
    checkpoints = {**_point_baselines(cfg, build, points, steps), **checkpoints}
    results = _evaluate(cfg, build, checkpoints, steps)
    with steps("report"):
        from cgisnet.report.cli import write_report

        first = cfg.splits[0]
        report_md = write_report(list(results[first].values()), out / "report")
    if cfg.results_md is not None:
        with steps("results document"):
            from cgisnet.report.results_doc import write_results_doc

            write_results_doc(
                cfg.results_md,
                results,
                {m: out / "runs" / m for m in runs},
                dict(steps.seconds),
                _about(cfg, runs, build),
            )
    _summary(cfg, results, report_md, time.perf_counter() - start, cpu_seconds() - start_cpu)
    return {
        "results": results,
        "seconds": steps.seconds,
        "cpu_seconds": steps.cpu_seconds,
        "report": report_md,
    }


def _train(cfg: PipelineConfig, build: Path, runs: dict[str, str], steps: _Steps) -> dict:
    from cgisnet.train.place import train_place
    from cgisnet.train.presets_place import PRESETS as PLACE_PRESETS
    from cgisnet.train.presets_segmentation import PRESETS as SEGMENTATION_PRESETS
    from cgisnet.train.segmentation import train_segmentation

    seg = _preset(SEGMENTATION_PRESETS, cfg.stage1_preset, "stage-1")
    places = {m: PLACE_PRESETS[p] for m, p in runs.items()}
    stage1 = {True: cfg.out / "runs" / "stage1", False: cfg.out / "runs" / "stage1_no_colour"}
    colours = sorted({p.input.use_colour for p in places.values() if not p.encoder.train})
    with steps("stage 1 (segmentation)"):
        for colour in reversed(colours):  # with colour first: the one the paper's model uses
            seg_cfg = replace(seg, input=replace(seg.input, use_colour=colour))
            if not colour:
                seg_cfg = replace(seg_cfg, name=f"{seg.name}, w/o colour")
            train_segmentation(build, stage1[colour], seg_cfg, cfg.device)
    checkpoints = {}
    for method, place in places.items():
        with steps(f"stage 2 ({place.name})"):
            first = None if place.encoder.train else stage1[place.input.use_colour] / "best.pt"
            train_place(build, cfg.out / "runs" / method, place, first, cfg.device)
        checkpoints[method] = str(cfg.out / "runs" / method / "best.pt")
    return {**checkpoints, "histogram": "histogram", "random": "random"}


def point_runs(cfg: PipelineConfig) -> dict[str, str]:
    """Method → preset of each `point_baselines` entry, checked before any work."""
    from cgisnet.train.cli_point import METHODS

    runs = {}
    for entry in cfg.point_baselines:
        method, _, preset = entry.partition(":")
        if method not in METHODS:
            raise ConfigError(
                f"point baseline {entry!r}: unknown method {method!r}; choose "
                f"from {', '.join(sorted(METHODS))}"
            )
        preset = preset or METHODS[method].default_preset
        _preset(METHODS[method].presets, preset, f"{method}")
        runs[method] = preset
    return runs


def point_inputs(points: dict[str, str]) -> set[str]:
    """What the point baselines `points` (method → preset) read: "clouds", "points4096", …"""
    from cgisnet.train.cli_point import METHODS

    return {METHODS[m].reads(METHODS[m].presets[p].model) for m, p in points.items()}


def _point_baselines(
    cfg: PipelineConfig, build: Path, points: dict[str, str], steps: _Steps
) -> dict[str, str]:
    """Train each point baseline (resumed / kept like the stages); method → its best.pt."""
    from cgisnet.train.cli_point import METHODS
    from cgisnet.train.point_baseline import train_point_baseline

    trained = {}
    for method, preset in points.items():
        with steps(f"{method} ({preset})"):
            run = cfg.out / "runs" / method
            train_point_baseline(
                METHODS[method],
                build,
                run,
                METHODS[method].presets[preset],
                cfg.device,
                progress=False,
            )
        trained[method] = str(run / "best.pt")
    return trained


def _vocabulary(cfg: PipelineConfig, build: Path, steps: _Steps) -> dict[str, str]:
    """The SIFT + BoW vocabulary (kept when a previous run learnt it with the same settings)."""
    from cgisnet.baselines.sift_bow import PRESETS as BOW_PRESETS
    from cgisnet.train.cli_bow import summary_line, train_vocabulary

    bow = _preset(BOW_PRESETS, cfg.sift_bow_preset, "SIFT + BoW")
    out = cfg.out / "runs" / "sift_bow" / "vocabulary.npz"
    with steps("SIFT + BoW vocabulary"):
        vocabulary, learnt = train_vocabulary(build, out, bow, "train", reuse=True)
        log.info("%s%s", summary_line(vocabulary, "train", out), "" if learnt else " (kept)")
    return {"sift_bow": str(out)}


def _evaluate(cfg: PipelineConfig, build: Path, methods: dict, steps: _Steps) -> dict:
    from cgisnet.retrieval.describer import is_checkpoint_spec, load_describer
    from cgisnet.retrieval.evaluate import evaluate_split

    results: dict[str, dict[str, Path]] = {}
    folder = cfg.out / "results"
    for split in cfg.splits:
        with steps(f"evaluation on the {split} split"):
            for name, spec in methods.items():
                path = folder / (f"{name}.json" if split == "test" else f"{split}/{name}.json")
                evaluate_split(
                    build,
                    split,
                    load_describer(spec, cfg.device),
                    path,
                    config={"method_spec": spec},
                    checkpoint=spec if is_checkpoint_spec(spec) else None,
                )
                results.setdefault(split, {})[name] = path
    return results


def _about(cfg: PipelineConfig, runs: dict[str, str], build: Path) -> list[str]:
    """The results document's description of the run."""
    from cgisnet.io.manifest import Manifest

    manifest = Manifest.read(build)
    world = (
        f"the ScanNet-layout folder `{cfg.scans}`"
        if cfg.scans is not None
        else f"a generated world of {cfg.scenes} scenes × {cfg.scans_per_scene} scans "
        f"(seed {cfg.seed})"
    )
    sizes = ", ".join(
        f"{split} {len(manifest.split_keyframes(split))}" for split in ("train", "val", "test")
    )
    return [
        f"- Data: {world}; keyframes per split: {sizes}.",
        f"- Stage 1: preset `{cfg.stage1_preset}`. Stage 2: "
        + ", ".join(f"{m} `{p}`" for m, p in runs.items())
        + " (`cgisnet train-place --preset`)."
        + (
            f" SIFT + BoW: vocabulary preset `{cfg.sift_bow_preset}` (`cgisnet train-bow`)."
            if cfg.sift_bow_preset
            else ""
        )
        + "".join(
            f" {m}: preset `{p}` (`cgisnet train-point`)." for m, p in point_runs(cfg).items()
        ),
        f"- Device: {cfg.device}. Splits evaluated: {', '.join(cfg.splits)}.",
    ]


def _summary(
    cfg: PipelineConfig, results: dict, report_md: Path, seconds: float, cpu: float
) -> None:
    from cgisnet.retrieval.results import read_results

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
