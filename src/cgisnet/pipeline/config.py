"""What a pipeline run makes (`PipelineConfig`), and its presets: `cgisnet demo` and `cgisnet bench`."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from cgisnet.report.write import ReportConfig
from cgisnet.scannetpr.config import BuildConfig
from cgisnet.synth.config import SynthConfig


@dataclass(frozen=True)
class PipelineConfig:
    """What a pipeline run makes; `cgisnet demo` and `cgisnet bench` are two presets of it."""

    world: SynthConfig = field(default_factory=lambda: SynthConfig(scenes=10, scans_per_scene=3))
    """The synthetic world (unused when the run is given a ScanNet-layout folder of scans)."""
    build: BuildConfig = field(default_factory=BuildConfig)
    """The ScanNetPR build (crop recipe, keyframe rule, …); the point baselines' clouds are made
    only when a baseline of the run reads them."""
    train_rooms: int | None = None
    """Build only the first N rooms (scenes, by id) of the train split; the val and test splits
    stay whole (the data-scaling study trains on growing N with fixed val and test rooms).
    None: every train room."""
    workers: int = 2
    """Processes for world generation and the build (results do not depend on it)."""
    device: str = "auto"
    """Training / inference device."""
    stage1_preset: str = "demo"
    """Stage-1 preset (`cgisnet train-segmentation --preset`)."""
    stage2_preset: str = "demo"
    """Stage-2 preset of CGiS-Net (`cgisnet train-place --preset`)."""
    no_semantics_preset: str | None = "demo_no_semantics"
    """Stage-2 preset of the w/o-semantics variant; None skips it."""
    ablations: tuple[str, ...] = ()
    """Further stage-2 presets (e.g. bench_no_colour); one without colour gets a stage 1 trained
    without colour."""
    baselines: tuple[str, ...] = ("sift_bow:demo",)
    """Trained baselines, as "METHOD:PRESET" of the method registry (e.g. "sift_bow:demo",
    "pointnetvlad:demo"), trained on the train split and evaluated in this order, before
    CGiS-Net; the build then also makes the clouds they read."""
    references: tuple[str, ...] = ("histogram", "random")
    """Methods that need no training, evaluated after CGiS-Net."""
    splits: tuple[str, ...] = ("test",)
    """Splits every method is evaluated on (the report shows the first)."""
    report: ReportConfig = field(default_factory=ReportConfig)
    """What the report of the first split draws (figures, query pages and their thumbnails)."""
    results_md: Path | None = None
    """Where to write the results document (recalls per split, curves, failures); None: none."""
    title: str = "demo"
    """Name of the run in its log lines."""

    def __post_init__(self) -> None:
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")
        if not self.splits:
            raise ValueError("splits must name at least one split")
        if self.train_rooms is not None and self.train_rooms < 1:
            raise ValueError(f"train_rooms must be >= 1 or null, got {self.train_rooms}")


DEMO = PipelineConfig(
    title="demo",
    no_semantics_preset=None,
    baselines=("pointnetvlad:demo", "sift_bow:demo"),
)
"""The demo: 10 scenes × 3 scans, the `demo` presets of both stages, CGiS-Net against SIFT + BoW
(the `demo` vocabulary), PointNetVLAD (`demo` preset, on the builder's 4,096-point clouds cut to
256), the histogram and random descriptors (≤ 15 minutes on 2 cores). The w/o-semantics
ablation is `--set no_semantics_preset=demo_no_semantics` (+1.5 min); `cgisnet bench` runs it at
scale."""

BENCH_ABLATIONS = ("bench_no_colour", "bench_no_geometry", "bench_fixed_density")
"""The paper's other ablations at bench scale (stage-2 presets)."""

BENCH = PipelineConfig(
    world=SynthConfig(scenes=20, scans_per_scene=3),
    stage1_preset="bench",
    stage2_preset="bench",
    no_semantics_preset="bench_no_semantics",
    splits=("test", "train", "val"),
    results_md=Path("docs/results.md"),
    title="bench",
)
"""The bench: CGiS-Net + w/o semantics + histogram + random in about 90 minutes on 2 cores; the
paper's other ablations are `--set ablations='["bench_no_colour", …]'` (`BENCH_ABLATIONS`)."""

PRESETS: dict[str, PipelineConfig] = {"demo": DEMO, "bench": BENCH}
"""`cgisnet demo` runs `demo`, `cgisnet bench` runs `bench`."""
