"""The pipeline's training steps: stage 1, CGiS-Net's stage-2 runs, and the trained baselines.

Every run goes through the method registry (`cgisnet.methods.registry`), with the presets a user
would pass to the matching command, and resumes (or keeps) what an earlier run finished.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from cgisnet.io.errors import ConfigError, MissingInputError
from cgisnet.methods.cgisnet.stage1 import train_segmentation
from cgisnet.methods.cgisnet.stage1_presets import PRESETS as STAGE1_PRESETS
from cgisnet.methods.registry import get_method
from cgisnet.pipeline.config import PipelineConfig
from cgisnet.pipeline.steps import Steps

CGISNET = "cgisnet"


def _preset(presets: dict, name: str, what: str):
    if name not in presets:
        raise ConfigError(
            f"unknown {what} preset {name!r}; choose from {', '.join(sorted(presets))}"
        )
    return presets[name]


def stage2_runs(cfg: PipelineConfig) -> dict[str, str]:
    """Run name -> stage-2 preset of every CGiS-Net run ("cgisnet", "no_semantics", ablations)."""
    presets = get_method(CGISNET).presets
    runs = {"cgisnet": cfg.stage2_preset}
    if cfg.no_semantics_preset:
        runs["no_semantics"] = cfg.no_semantics_preset
    for name in cfg.ablations:
        runs[name] = name
    for name in runs.values():
        _preset(presets, name, "stage-2")
    return runs


def baseline_runs(cfg: PipelineConfig) -> dict[str, str]:
    """Method -> preset of each `baselines` entry ("METHOD:PRESET"), checked before any work."""
    runs = {}
    for entry in cfg.baselines:
        name, _, preset = entry.partition(":")
        try:
            method = get_method(name)
        except ConfigError as exc:
            raise ConfigError(f"baseline {entry!r}: {exc}") from None
        if method.train is None or name == CGISNET:
            raise ConfigError(f"baseline {entry!r}: {name} is not a trained baseline")
        preset = preset or method.default_preset
        _preset(method.presets, preset, name)
        runs[name] = preset
    return runs


def baseline_inputs(runs: dict[str, str]) -> set[str]:
    """What the baselines `runs` (method -> preset) read: "clouds", "images", "points4096", …"""
    out = set()
    for name, preset in runs.items():
        method = get_method(name)
        out.add(method.reads(method.presets[preset]))
    return out


def train_cgisnet(
    cfg: PipelineConfig, out: Path, build: Path, runs: dict[str, str], steps: Steps
) -> dict[str, str]:
    """Stage 1 (with colour, and without it when a run needs that), then every stage-2 run;
    run name -> its `best.pt`."""
    seg = _preset(STAGE1_PRESETS, cfg.stage1_preset, "stage-1")
    method = get_method(CGISNET)
    places = {name: method.presets[preset] for name, preset in runs.items()}
    root = out / "runs" if cfg.stage1_from is None else Path(cfg.stage1_from)
    stage1 = {True: root / "stage1", False: root / "stage1_no_colour"}
    colours = sorted({p.input.use_colour for p in places.values() if not p.encoder.train})
    with steps("stage 1 (segmentation)"):
        for colour in reversed(colours):  # with colour first: the one the paper's model uses
            if cfg.stage1_from is not None:
                if not (stage1[colour] / "summary.json").is_file():  # written when it ends
                    raise MissingInputError(
                        f"stage1_from {root}: no finished stage-1 run {stage1[colour].name}/ "
                        "(best.pt and summary.json) there"
                    )
                continue
            seg_cfg = replace(seg, input=replace(seg.input, use_colour=colour))
            if not colour:
                seg_cfg = replace(seg_cfg, name=f"{seg.name}, w/o colour")
            train_segmentation(build, stage1[colour], seg_cfg, cfg.device)
    checkpoints = {}
    for name, place in places.items():
        with steps(f"stage 2 ({place.name})"):
            first = None if place.encoder.train else stage1[place.input.use_colour] / "best.pt"
            method.train(build, out / "runs" / name, place, cfg.device, stage1=first)
        checkpoints[name] = str(out / "runs" / name / "best.pt")
    return checkpoints


def train_baselines(
    cfg: PipelineConfig, out: Path, build: Path, runs: dict[str, str], steps: Steps
) -> dict[str, str]:
    """Train each baseline (resumed or kept like the stages); method -> its trained artifact."""
    trained = {}
    for name, preset in runs.items():
        method = get_method(name)
        run = out / "runs" / name
        with steps(f"{name} ({preset})"):
            method.train(build, run, method.presets[preset], cfg.device, progress=False)
        trained[name] = str(run / method.artifact)
    return trained
