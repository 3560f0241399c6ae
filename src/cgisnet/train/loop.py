"""The one training loop of both stages: device, DDP, threads, resume, best / last, metrics, curves,
summary and the run record. A stage supplies only a `Task`: its model, its epoch and its validation.

Per epoch e = 1 … `epochs`: `task.train_epoch(e)`, the scheduler steps, `task.validate(e)` every
`val_every` epochs and after the last; the record (epoch, lr, the task's numbers) is appended to
`metrics.jsonl`, the curves are redrawn, and the checkpoint is written — `best.pt` when the task's
`best_metric` improved (or every epoch when the task cannot validate: then the last is kept),
`epoch_XXXX.pt` every `checkpoint_every` epochs, then `last.pt`, last of all, so a run killed in
between redoes the epoch and rewrites the same files. With `validate_untrained` the record of
epoch 0 is the untrained model's validation.

A run resumes from its `last.pt` and ends with bit-identical checkpoints: everything random in an
epoch is a pure function of (seed, epoch, …) — the stage's own draws by construction, the global
RNGs because the loop seeds them from (`loop.seed`, epoch) at each epoch boundary
(`runtime.seed_epoch`) — and the checkpoint holds the weights, optimiser, scheduler, global RNG
states (as they are after the epoch) and the epoch. So a killed and resumed run writes `last.pt` /
`best.pt` equal to an uninterrupted run's in every tensor and field but the wall-clock timings of
the epoch's record (`epoch_s`, and the task's own: `train_seconds`, `train_points_per_s`,
`val_s`). It refuses to resume with a config that differs in anything but the fields that do not
change what an epoch computes (`RESUMABLE`, plus the task's own), and a `last.pt` that is not a
readable checkpoint of this loop (missing or ill-typed fields, weights or optimiser state that do
not fit the run) is a `FormatError` naming it, never a fresh start over it.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from tqdm import tqdm

from cgisnet.io.bounds import MAX_COUNT, MAX_THREADS, check_between, check_seed
from cgisnet.io.config import config_to_dict
from cgisnet.io.jsonio import write_json
from cgisnet.io.layout import RunLayout
from cgisnet.io.machine import machine_info
from cgisnet.models.checkpoint import save_checkpoint
from cgisnet.models.device import resolve_device
from cgisnet.train.records import MetricsLog, check_finite, plot_curves
from cgisnet.train.resume import restore, resume_state
from cgisnet.train.runtime import (
    Distributed,
    barrier,
    init_distributed,
    rng_state,
    seed_epoch,
    torch_threads,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LoopConfig:
    """How long a run trains and what it runs on (both stages)."""

    epochs: int = 60
    """Epochs to train in total; a resumed run stops here too."""
    val_every: int = 1
    """Validate every this many epochs (and after the last)."""
    checkpoint_every: int = 0
    """Also keep `epoch_XXXX.pt` every this many epochs; 0 = only last / best."""
    num_workers: int = 0
    """DataLoader worker processes preparing the inputs (pyramids, neighbours)."""
    num_threads: int | None = 1
    """torch intra-op CPU threads during the run (None = leave torch's setting). 1 by default:
    results depend on the thread count (float sums in another order), so a fixed count makes them
    the same on every machine, and one thread does not collapse when another process holds a core
    (OpenMP threads spin-wait for each other; benchmarks/bench_threads.py)."""
    seed: int = 0
    """Seeds what the stage draws outside its data (weight init, batch order)."""

    def __post_init__(self) -> None:
        if self.epochs < 0 or self.val_every < 1 or self.checkpoint_every < 0:
            raise ValueError("need epochs >= 0, val_every >= 1 and checkpoint_every >= 0")
        if self.num_workers < 0 or (self.num_threads is not None and self.num_threads < 1):
            raise ValueError("need num_workers >= 0 and num_threads >= 1 (or None)")
        if self.num_threads is not None:
            check_between("num_threads", self.num_threads, 1, MAX_THREADS)
        check_between("num_workers", self.num_workers, 0, MAX_THREADS)
        check_between("epochs", self.epochs, 0, MAX_COUNT)
        check_seed("seed", self.seed)


RESUMABLE = (
    "loop.epochs",
    "loop.val_every",
    "loop.checkpoint_every",
    "loop.num_workers",
    "loop.num_threads",
)
"""Config fields a resumed run may change (they do not change what an epoch computes)."""


class Task(Protocol):
    """What a stage plugs into the loop."""

    name: str
    """The method's name (logs, summary)."""
    best_metric: str
    """The validation number whose increase makes an epoch the best (e.g. "val_miou")."""
    curve_keys: tuple[str, ...]
    """Metrics drawn in `curves.png`."""
    validate_untrained: bool
    """Validate once before training (recorded as epoch 0)."""
    resumable: tuple[str, ...]
    """Config fields, beside `RESUMABLE`, that a resumed run may change."""
    optimizer: torch.optim.Optimizer
    scheduler: Any

    def setup(self, device: torch.device, dist: Distributed, resumed: dict | None) -> None:
        """Build data, network, optimiser and scheduler (`resumed`: the checkpoint resumed from,
        whose calibration the task may reuse)."""

    def can_validate(self) -> bool:
        """Whether there is a validation split."""

    def train_epoch(self, epoch: int) -> dict[str, Any]:
        """Train one epoch (1-based); the numbers to record."""

    def validate(self, epoch: int) -> dict[str, Any]:
        """Validation numbers (every rank calls it; ranks without results return {})."""

    def checkpoint_fields(self) -> dict[str, Any]:
        """The network and everything needed to rebuild it alone."""

    def load_checkpoint_fields(self, state: dict[str, Any]) -> None:
        """Restore what `checkpoint_fields` saved (the weights being trained)."""

    def check_resumable(self, state: dict[str, Any], path: Path) -> None:
        """Refuse a checkpoint this task cannot continue (beyond the config comparison)."""

    def run_info(self) -> dict[str, Any]:
        """What the run record and every checkpoint hold besides the config (dataset, …)."""

    def summary(self) -> dict[str, Any]:
        """Task numbers for the summary (calibration, counts, cache, …)."""


def run_training(
    task: Task,
    config: Any,
    loop: LoopConfig,
    run_dir: str | Path,
    device: str = "auto",
    resume: bool = True,
    progress: bool = True,
) -> dict[str, Any]:
    """Train `task` into `run_dir` (resuming from its `last.pt` when `resume`); returns the summary
    (also written to `summary.json`). `config` is the task's resolved config (recorded)."""
    with torch_threads(loop.num_threads):
        return _run(
            task, config_to_dict(config), loop, RunLayout(Path(run_dir)), device, resume, progress
        )


def _run(task, config: dict, loop: LoopConfig, layout: RunLayout, device, resume, progress):
    dev = resolve_device(device)
    dist = init_distributed(dev)
    if dev.type == "cuda":
        torch.cuda.set_device(dev)
    state = None
    if resume and layout.last.exists():  # a folder there is an error, not a fresh start
        state = resume_state(layout.last, dev, config, (*RESUMABLE, *task.resumable))
    task.setup(dev, dist, state)
    metrics = MetricsLog(layout.metrics)
    best, best_epoch, start = -np.inf, None, 0
    if state is not None:
        task.check_resumable(state, layout.last)
        restore(task, state, layout.last)
        start, best_epoch = state["epoch"], state["best"]["epoch"]
        best = -np.inf if state["best"]["value"] is None else float(state["best"]["value"])
        log.info("resumed from %s after epoch %d", layout.last, start)
    info = {**task.run_info(), "device": str(dev)}
    if dist.is_main:
        layout.root.mkdir(parents=True, exist_ok=True)
        metrics.truncate_after(start if state is not None else -1)
        write_json(layout.config, {"config": config, **info})
    first = start + 1 if state is not None else (0 if task.validate_untrained else 1)
    epoch_s: list[float] = []
    bar = tqdm(
        range(first, loop.epochs + 1),
        desc=task.name,
        unit="epoch",
        disable=not (progress and dist.is_main),
    )
    for epoch in bar:
        seed_epoch(loop.seed, epoch)  # before anything of the epoch draws (see the docstring)
        record: dict[str, Any] = {"epoch": epoch, "lr": task.optimizer.param_groups[0]["lr"]}
        if epoch > 0:
            t0 = time.perf_counter()
            record |= task.train_epoch(epoch)
            check_finite(record, epoch, layout.root)
            task.scheduler.step()
            epoch_s.append(time.perf_counter() - t0)
            record["epoch_s"] = epoch_s[-1]
        if epoch == 0 or epoch % loop.val_every == 0 or epoch == loop.epochs:
            record |= task.validate(epoch)
        value = record.get(task.best_metric)
        improved = (value is not None and value > best) or not task.can_validate()
        if improved:
            best, best_epoch = (best if value is None else value), epoch
        if dist.is_main:
            metrics.append(record)
            plot_curves(metrics.read(), task.curve_keys, layout.curves)
            _save(layout, task, config, info, epoch, record, best, best_epoch, improved, loop)
            log.info("%s epoch %d: %s", task.name, epoch, _line(record, task.best_metric, best))
        barrier(dist)
    return _summarise(
        task, layout, metrics.read() if dist.is_main else [], best_epoch, epoch_s, dist
    )


def _save(layout, task, config, info, epoch, record, best, best_epoch, improved, loop) -> None:
    state = {
        **task.checkpoint_fields(),
        **info,
        "config": config,
        "epoch": epoch,
        "optimizer": task.optimizer.state_dict(),
        "scheduler": task.scheduler.state_dict(),
        "rng": rng_state(),
        "best": {
            "metric": task.best_metric,
            "value": None if best == -np.inf else best,
            "epoch": best_epoch,
        },
        "metrics": record,
    }
    if improved:
        save_checkpoint(layout.best, state)
    if loop.checkpoint_every > 0 and epoch % loop.checkpoint_every == 0:
        save_checkpoint(layout.epoch_checkpoint(epoch), state)
    save_checkpoint(layout.last, state)


def _line(record: dict, metric: str, best: float) -> str:
    parts = [f"{k} {record[k]:.4f}" for k in ("loss", "train_loss") if k in record]
    value = record.get(metric)
    parts.append(f"{metric} {'-' if value is None else f'{value:.3f}'}")
    if best != -np.inf:
        parts.append(f"(best {best:.3f})")
    return ", ".join(parts)


def _summarise(task, layout: RunLayout, records, best_epoch, epoch_s, dist) -> dict[str, Any]:
    metric = task.best_metric
    values = [(r["epoch"], r[metric]) for r in records if r.get(metric) is not None]
    by_epoch = dict(values)
    summary = {
        "name": task.name,
        "run": str(layout.root),
        "rank": dist.rank,
        "epochs": records[-1]["epoch"] if records else 0,
        "best_metric": metric,
        "best_epoch": best_epoch,
        f"best_{metric}": by_epoch.get(best_epoch),
        f"untrained_{metric}": by_epoch.get(0),
        f"final_{metric}": values[-1][1] if values else None,
        f"{metric}_per_epoch": [v for _, v in values],
        "epoch_s_mean": float(np.mean(epoch_s)) if epoch_s else None,
        "checkpoint_best": str(layout.best) if best_epoch is not None else None,
        "checkpoint_last": str(layout.last),
        "machine": machine_info(),  # float results depend on the CPU (cgisnet.io.machine)
        **task.summary(),
    }
    if dist.is_main:
        write_json(layout.summary, summary)
        log.info(
            "%s done: best %s %s at epoch %s (untrained %s, final %s) -> %s",
            task.name,
            metric,
            _fmt(summary[f"best_{metric}"]),
            best_epoch,
            _fmt(summary[f"untrained_{metric}"]),
            _fmt(summary[f"final_{metric}"]),
            layout.root,
        )
    return summary


def _fmt(value: Any) -> str:
    return "-" if value is None else f"{value:.3f}"
