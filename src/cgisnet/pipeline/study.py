"""The data-scaling study: one world, fixed val and test rooms, the pipeline on growing train sets.

`run_study(cfg, out)` generates the study's world once (`out/world`), then runs the pipeline
(`cfg.run`: build, stage 1, stage 2, the baselines, evaluation on every split) for each size of
`cfg.train_rooms` into `out/rooms_NNN`, keeping only the first N train rooms of the world
(`PipelineConfig.train_rooms`); the val and test rooms are the same for every size. Every step of
every size is the pipeline's (idempotent), so a killed study started again resumes where it
stopped; `out/study.json` records, after each size, its wall and CPU seconds per step and its
results. The study's document (`report.study_doc`) is written at the end, and after each size
with what is there so far.
"""

from __future__ import annotations

import fcntl
import logging
import time
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path

from cgisnet.io.jsonio import read_json_or_none, write_json
from cgisnet.methods.registry import get_method
from cgisnet.pipeline.config import BENCH, PipelineConfig
from cgisnet.pipeline.run import run_pipeline
from cgisnet.pipeline.steps import cpu_seconds
from cgisnet.report.write import ReportConfig
from cgisnet.synth.config import SynthConfig
from cgisnet.synth.world import generate_world

log = logging.getLogger(__name__)

STUDY_FILE = "study.json"

STUDY_WORLD = SynthConfig(scenes=170, train_fraction=100 / 170, val_fraction=20 / 170)
"""100 train rooms (2.1 scans each on average), 20 val and 50 test rooms of one scan each."""

UNSEEN_WORLD = SynthConfig(
    scenes=30,
    seed=2027,
    train_fraction=0.0,
    val_fraction=0.0,
    color_width=640,
    color_height=480,
    styles_per_room_type=4,
    room_colour_jitter=0.08,
    room_size_spread=0.25,
    furniture_size_jitter=0.2,
    exposure_spread=0.3,
    white_balance_spread=0.1,
    walk_speed_m_s=0.5,
    camera_height_m=(1.0, 1.8),
)
"""A world the study never trains on: another seed (rooms, colour schemes, trajectories), twice
the colour resolution, twice the exposure and white-balance spread, larger rooms and furniture
spread, a faster and wider-ranging operator; its 28 test rooms have one scan each."""

STUDY_RUN = replace(
    BENCH,
    stage2_preset="study",
    no_semantics_preset="study_no_semantics",
    baselines=("pointnetvlad:demo", "minkloc3d:demo", "dh3d:demo", "sift_bow:demo"),
    splits=("test", "val", "train"),
    report=ReportConfig(thumbnail_limit=100),
    title="study",
)
"""One size of the study: stage 1 `bench` (trained once, at the largest size), stage 2 `study`
and `study_no_semantics`, the point baselines' and SIFT + BoW's CPU presets, every method on
the test, val and train splits."""


@dataclass(frozen=True)
class StudyConfig:
    """What the data-scaling study trains and where its document goes."""

    world: SynthConfig = field(default_factory=lambda: STUDY_WORLD)
    """The study's world: enough train rooms for the largest size, and the fixed val and test
    rooms (one scan each by the world's defaults)."""
    train_rooms: tuple[int, ...] = (12, 25, 50, 100)
    """Train-set sizes (rooms), each a pipeline run of its own: the largest first (its stage 1
    serves every size), then the others in this order."""
    run: PipelineConfig = field(default_factory=lambda: STUDY_RUN)
    """The pipeline run of one size (its `world`, `train_rooms` and `stage1_from` are the
    study's)."""
    ablations: tuple[str, ...] = ("study_no_colour", "study_no_geometry", "study_fixed_density")
    """Stage-2 presets of the paper's other variants, run at the largest size only, after every
    size (one without colour gets a stage 1 without colour)."""
    transfer_scans: tuple[Path, ...] = ()
    """ScanNet-layout folders of other data (e.g. an imported real RGB-D sequence,
    `cgisnet import-rgbd`) on which the largest size's methods are evaluated too: every scan of a
    folder without split lists is a test scan."""
    transfer_world: SynthConfig | None = field(default_factory=lambda: UNSEEN_WORLD)
    """A world made with a seed and settings the training never saw, on whose test split the
    largest size's methods are evaluated too; None: none."""
    results_md: Path | None = Path("docs/results.md")
    """The study's document (tables, plots beside it in `images/`); None: none."""
    title: str = "study"
    """Name of the study in its log lines."""
    command: str = "cgisnet study --out study"
    """The command that makes this study, printed in its document."""
    only: tuple[int, ...] = ()
    """Run only these sizes of `train_rooms` (empty: all): two processes can share the study's
    two cores, one running the largest size (with its ablations and the transfer targets), the
    other the smaller sizes once the largest size's stage 1 is finished."""

    def __post_init__(self) -> None:
        if not self.train_rooms or any(n < 1 for n in self.train_rooms):
            raise ValueError(f"train_rooms must be sizes >= 1, got {self.train_rooms}")
        if len(set(self.train_rooms)) != len(self.train_rooms):
            raise ValueError(f"train_rooms must be distinct, got {self.train_rooms}")
        if not set(self.only) <= set(self.train_rooms):
            raise ValueError(f"only {self.only} must be sizes of train_rooms {self.train_rooms}")


def size_folder(out: Path, rooms: int) -> Path:
    return out / f"rooms_{rooms:03d}"


def run_study(cfg: StudyConfig, out: Path) -> dict:
    """Every size of the study in turn (see the module docstring); returns the study record."""
    from cgisnet.report.study_doc import write_study_doc

    out = Path(out)
    world = out / "world"
    start = time.perf_counter()
    log.info("%s: world of %d rooms -> %s", cfg.title, cfg.world.scenes, world)
    generate_world(replace(cfg.world, workers=cfg.run.workers), world)
    largest = max(cfg.train_rooms)
    shared = size_folder(out, largest) / "runs"
    order = [largest, *(n for n in cfg.train_rooms if n != largest)]
    chosen = set(cfg.only or cfg.train_rooms)
    jobs = [(n, ()) for n in order if n in chosen]
    if cfg.ablations and largest in chosen:
        jobs.append((largest, cfg.ablations))
    for rooms, ablations in jobs:
        run = replace(
            cfg.run,
            train_rooms=rooms,
            stage1_from=None if rooms == largest else shared,
            ablations=ablations,
            results_md=None,
            title=f"{cfg.title} {rooms}",
        )
        t0, c0 = time.perf_counter(), cpu_seconds()
        done = run_pipeline(run, size_folder(out, rooms), world)
        this_run = {
            "seconds": done["seconds"],
            "cpu_seconds": done["cpu_seconds"],
            "wall_s": time.perf_counter() - t0,
            "cpu_s": cpu_seconds() - c0,
        }
        results = {
            split: {m: str(Path(p).relative_to(out)) for m, p in methods.items()}
            for split, methods in done["results"].items()
        }
        record = _record_size(out, rooms, results, this_run)
        log.info(
            "%s: %d train rooms done in %.0f s (this run)",
            cfg.title,
            rooms,
            time.perf_counter() - t0,
        )
        if cfg.results_md is not None:
            write_study_doc(cfg, out, record)
    transfer = transfer_targets(cfg, out) if largest in chosen else {}
    if transfer:
        found = evaluate_transfer(cfg, out, transfer)
        with _locked(out):
            record = read_json_or_none(out / STUDY_FILE) or {"sizes": {}}
            record["transfer"] = found
            write_json(out / STUDY_FILE, record)
        if cfg.results_md is not None:
            write_study_doc(cfg, out, record)
    record = read_json_or_none(out / STUDY_FILE) or {"sizes": {}}
    log.info("%s: done in %.0f s -> %s", cfg.title, time.perf_counter() - start, out / STUDY_FILE)
    return record


@contextmanager
def _locked(out: Path):
    """`study.json`'s read-modify-write, one process at a time (two may share a study)."""
    out.mkdir(parents=True, exist_ok=True)
    with open(out / ".study.lock", "w") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _record_size(out: Path, rooms: int, results: dict, this_run: dict) -> dict:
    """`study.json` with this size's results and one more completed invocation (every completed
    invocation is kept: a re-run skips what is done, so the sums are the work the size took)."""
    with _locked(out):
        record = read_json_or_none(out / STUDY_FILE) or {"sizes": {}}
        runs = record["sizes"].get(str(rooms), {}).get("runs", [])
        record["sizes"][str(rooms)] = {
            "folder": size_folder(out, rooms).name,
            "results": results,
            "runs": [*runs, this_run],
        }
        write_json(out / STUDY_FILE, record)
    return record


def transfer_targets(cfg: StudyConfig, out: Path) -> dict[str, Path]:
    """name → ScanNet-layout folder of every transfer target (the unseen world made here)."""
    targets = {Path(p).name: Path(p) for p in cfg.transfer_scans}
    if cfg.transfer_world is not None:
        w = cfg.transfer_world
        folder = out / "transfer" / f"world_seed{w.seed}"
        generate_world(replace(w, workers=cfg.run.workers), folder)
        targets[f"unseen world (seed {w.seed})"] = folder
    return targets


def evaluate_transfer(cfg: StudyConfig, out: Path, targets: dict[str, Path]) -> dict:
    """The largest size's methods on each target's test split: name → method → results path."""
    from cgisnet.methods.evaluation import evaluate_method
    from cgisnet.pipeline.training import baseline_inputs, baseline_runs, stage2_runs
    from cgisnet.scannetpr.pipeline import run_build

    largest = max(cfg.train_rooms)
    runs = size_folder(out, largest) / "runs"
    baselines = baseline_runs(cfg.run)
    methods = {
        **{n: str(runs / n / get_method(n).artifact) for n in baselines},
        **{n: str(runs / n / "best.pt") for n in stage2_runs(cfg.run)},
        **{n: n for n in cfg.run.references},
    }
    kinds = baseline_inputs(baselines)
    build_cfg = replace(
        cfg.run.build, points4096="points4096" in kinds, points8192="points8192" in kinds
    )
    found = {}
    for i, (name, scans) in enumerate(targets.items()):
        build = out / "transfer" / f"build_{i}"
        run_build(scans, build, build_cfg, workers=cfg.run.workers, progress=False)
        for method, spec in methods.items():
            path = out / "transfer" / f"results_{i}" / f"{method}.json"
            evaluate_method(build, "test", spec, path, device=cfg.run.device, progress=False)
            found.setdefault(name, {})[method] = str(path.relative_to(out))
    return found


CPU_STUDY = StudyConfig(
    run=replace(STUDY_RUN, baselines=("pointnetvlad:demo",), no_semantics_preset=None),
    ablations=(),
    command="cgisnet study --out study --preset cpu",
)
"""The study as two CPU cores afford it (about 4 h of wall-clock, two processes): CGiS-Net, the histogram, random and
PointNetVLAD at every size (its 4,096-point clouds keep every size's build the same), without the
w/o-semantics run, the other ablations and the other trained baselines."""

PRESETS: dict[str, StudyConfig] = {"default": StudyConfig(), "cpu": CPU_STUDY}
"""`cgisnet study` starts from `default`; `--preset cpu` is the trimmed study of docs/results.md."""
