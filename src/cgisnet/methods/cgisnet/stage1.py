"""Stage 1: train the KP-FCNN for semantic segmentation on the build's train split (docs/paper.md B).

SGD (docs/paper.md B.3) with offsets at lr × `deform_lr_factor` (from the KPConvConfig), LR × decay per
epoch, gradient clipping by value, loss = cross-entropy over valid points (-1 ignored) + the
deformable regulariser (docs/paper.md A.5). Each epoch is validated over the whole val split (mIoU over the
classes present, per-class IoU, confusion matrix → `confusion.png`). Neighbour limits (90 % rule),
the point cap (80th percentile when not set) and the batch point budget are calibrated on the
train split once; they travel in the checkpoint (`kpconv_config`, `calibration`) so
`models.checkpoint.load_kpfcnn` rebuilds the network. The loop, resume and outputs are
`train.loop`'s: a killed run resumed from `last.pt` ends with bit-identical weights (CPU).
"""

from __future__ import annotations

import logging
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from cgisnet.data.batch import Collate
from cgisnet.data.clouds import (
    SegmentationClouds,
    XyzOnly,
    first_labelled_cloud,
    sizes_after_regrid,
    stage1_clouds,
)
from cgisnet.data.inputs import InputPipeline
from cgisnet.io.errors import ConfigError, FormatError, InputError
from cgisnet.io.layout import RunLayout
from cgisnet.io.manifest import Manifest
from cgisnet.kpconv.calibration import (
    calibrate_batch_limit,
    calibrate_max_in_points,
    calibrate_neighbor_limits,
)
from cgisnet.methods.cgisnet.stage1_epoch import confusion_matrix, train_one_epoch
from cgisnet.methods.cgisnet.stage1_metrics import chance_levels, iou_metrics, plot_confusion
from cgisnet.methods.cgisnet.stage1_presets import PRESETS, SegmentationConfig
from cgisnet.models.checkpoint import config_dict, kpconv_config_of
from cgisnet.models.config import KPConvConfig
from cgisnet.models.optim import offset_param_groups
from cgisnet.models.segmentation import KPFCNN
from cgisnet.train.batches import BatchList, epoch_batches, sequential_batches
from cgisnet.train.loop import run_training
from cgisnet.train.runtime import all_reduce_sum, broadcast_buffers, wrap_distributed

log = logging.getLogger(__name__)

__all__ = ["PRESETS", "SegmentationConfig", "SegmentationTask", "train_segmentation"]


def train_segmentation(
    dataset_dir: str | Path,
    out_dir: str | Path,
    cfg: SegmentationConfig,
    device: str = "auto",
    resume: bool = True,
    progress: bool = True,
) -> dict[str, Any]:
    """Train stage 1 from a build folder into `out_dir`; returns (and writes) the run summary."""
    if cfg.loop.epochs < 1:  # stage 1 validates no untrained network: 0 epochs write nothing
        raise ConfigError(f"loop.epochs must be >= 1 for stage 1, got {cfg.loop.epochs}")
    task = SegmentationTask(Path(dataset_dir), Path(out_dir), cfg, progress)
    return run_training(task, cfg, cfg.loop, out_dir, device, resume, progress)


class SegmentationTask:
    """Stage 1 as a `train.loop.Task`."""

    best_metric = "val_miou"
    curve_keys = ("train_loss", "train_accuracy", "val_miou", "val_accuracy", "lr")
    validate_untrained = False
    resumable: tuple[str, ...] = ()

    def __init__(self, dataset: Path, out: Path, cfg: SegmentationConfig, progress: bool) -> None:
        self.dataset, self.out, self.cfg, self.progress = dataset, out, cfg, progress
        self.name = cfg.name

    # ---------------------------------------------------------------- set-up

    def setup(self, device, dist, resumed: dict | None) -> None:
        cfg = self.cfg
        self.device, self.dist = device, dist
        manifest = Manifest.read(self.dataset)
        net = cfg.resolved_network()
        pipeline = InputPipeline(cfg.input, net.first_subsampling_dl_m, manifest.grid_m)
        train_clouds = stage1_clouds(manifest, "train", cfg.train_on == "frames")
        uncapped = replace(pipeline, config=replace(cfg.input, max_points=None))
        train = SegmentationClouds(manifest, train_clouds, uncapped)
        if len(train) == 0:
            raise InputError(f"{self.dataset}: split 'train' has no clouds to train on")
        if first_labelled_cloud(manifest, train_clouds) is None:  # else it "trains" on nothing
            raise InputError(
                f"{self.dataset}: no labelled point found in the train split ({len(train)} "
                "clouds, every point unlabelled or outside the ScanNet-20 classes); stage 1 "
                "needs scans with semantic labels"
            )
        sizes = sizes_after_regrid(train, cfg.loop.num_workers)
        if resumed is not None:
            last = RunLayout(self.out).last
            net = kpconv_config_of(resumed, last)
            max_in, limit = _stored_calibration(resumed, last)
        else:
            net, max_in, limit = self._calibrate(train, sizes, net)
        self.net, self.calibration = net, (max_in, limit)
        pipeline = replace(pipeline, config=replace(cfg.input, max_points=max_in))
        self.train_set = SegmentationClouds(manifest, train_clouds, pipeline)
        self.val_set = SegmentationClouds(manifest, manifest.split_keyframes("val"), pipeline)
        self.sizes = np.minimum(sizes, max_in)
        val_sizes = np.minimum(sizes_after_regrid(self.val_set, cfg.loop.num_workers), max_in)
        self.model = KPFCNN(net).to(device)
        groups = offset_param_groups(self.model, cfg.optimiser.lr, net.deform_lr_factor)
        opt = cfg.optimiser
        self.optimizer = torch.optim.SGD(
            groups, lr=opt.lr, momentum=opt.momentum, weight_decay=opt.weight_decay
        )
        self.scheduler = torch.optim.lr_scheduler.ExponentialLR(
            self.optimizer, gamma=opt.lr_decay_per_epoch
        )
        self.wrapped = wrap_distributed(self.model, dist, device)
        self.train_collate = Collate(net.pyramid(cfg.batches.random_grid_rotation))
        self.val_loader = self._loader(
            self.val_set,
            sequential_batches(val_sizes, limit, dist.world_size, dist.rank),
            Collate(net.pyramid(False)),
        )
        log.info(
            "stage 1: %d train / %d val clouds, cap %d points, budget %d points/batch, limits %s",
            len(self.train_set),
            len(self.val_set),
            max_in,
            limit,
            net.neighbor_limits,
        )

    def _calibrate(
        self, train: SegmentationClouds, sizes: np.ndarray, net: KPConvConfig
    ) -> tuple[KPConvConfig, int, int]:
        """(network with neighbour limits, point cap, batch point budget) from the train split
        (`sizes`: its cloud sizes after the re-grid, before the cap)."""
        cfg = self.cfg
        max_in = cfg.input.max_points or calibrate_max_in_points(sizes, 0.8)
        capped = train.with_pipeline(
            replace(train.pipeline, config=replace(cfg.input, max_points=max_in))
        )
        if net.neighbor_limits is None:
            rng = np.random.default_rng([cfg.loop.seed, 1])
            pick = np.sort(rng.permutation(len(train))[: cfg.batches.calibration_clouds])
            subset = torch.utils.data.Subset(XyzOnly(capped), pick.tolist())
            limits = calibrate_neighbor_limits(
                subset,
                net.pyramid(False),
                cfg.batches.neighbor_untouched_ratio,
                num_workers=cfg.loop.num_workers,
            )
            net = replace(net, neighbor_limits=tuple(limits))
        limit = calibrate_batch_limit(
            np.minimum(sizes, max_in), cfg.batches.batch_num, cfg.loop.seed
        )
        return net, int(max_in), int(limit)

    def _loader(self, dataset, batches, collate) -> torch.utils.data.DataLoader:
        return torch.utils.data.DataLoader(
            dataset,
            batch_sampler=BatchList(batches),
            collate_fn=collate,
            num_workers=self.cfg.loop.num_workers,
            pin_memory=self.device.type == "cuda",
        )

    # ---------------------------------------------------------------- the loop's calls

    def can_validate(self) -> bool:
        return len(self.val_set) > 0

    def train_epoch(self, epoch: int) -> dict[str, Any]:
        """One pass (0-based draws: epoch - 1); mean losses / accuracy over all ranks."""
        cfg, dist = self.cfg, self.dist
        self.train_set.set_epoch(epoch - 1)
        batches = epoch_batches(
            self.sizes,
            self.calibration[1],
            cfg.loop.seed,
            epoch - 1,
            cfg.batches.epoch_steps,
            dist.world_size,
            dist.rank,
        )
        loader = self._loader(self.train_set, batches, self.train_collate)
        return train_one_epoch(
            self.wrapped, loader, self.optimizer, cfg, self.net, self.device, dist, self.progress
        )

    def validate(self, epoch: int) -> dict[str, Any]:
        """Validation metrics (+ the confusion plot on rank 0); None values without data."""
        broadcast_buffers(self.wrapped, self.dist)
        conf = confusion_matrix(
            self.wrapped,
            self.val_loader,
            self.net.num_classes,
            self.device,
            self.dist.is_main and self.progress,
        )
        conf = all_reduce_sum(conf, self.dist).cpu().numpy()
        metrics = iou_metrics(conf)
        if self.dist.is_main and conf.sum() > 0:
            title = f"epoch {epoch}: val mIoU {metrics['val_miou']:.3f}"
            plot_confusion(conf, self.out / "confusion.png", title)
        return metrics

    def checkpoint_fields(self) -> dict[str, Any]:
        return {
            "model": self.model.state_dict(),
            "kpconv_config": config_dict(self.net),
            "calibration": self._calibration_record(),
        }

    def _calibration_record(self) -> dict[str, Any]:
        max_in, limit = self.calibration
        return {
            "max_in_points": max_in,
            "batch_limit_points": limit,
            "neighbor_limits": list(self.net.neighbor_limits or []),
        }

    def load_checkpoint_fields(self, state: dict[str, Any]) -> None:
        self.model.load_state_dict(state["model"])

    def check_resumable(self, state: dict[str, Any], path: Path) -> None:
        for key in ("model", "kpconv_config", "calibration"):
            if key not in state:
                raise InputError(f"{path}: {key}: missing (not a stage-1 checkpoint)")

    def run_info(self) -> dict[str, Any]:
        return {
            "stage": "segmentation",
            "dataset": str(self.dataset.resolve()),
            "calibration": self._calibration_record(),
        }

    def summary(self) -> dict[str, Any]:
        records = [r for r in _read_metrics(self.out) if r.get("val_class_points")]
        counts = np.asarray(records[-1]["val_class_points"] if records else [], np.int64)
        max_in, limit = self.calibration
        return {
            "chance": chance_levels(counts, self.net.num_classes) if counts.sum() > 0 else None,
            "neighbor_limits": list(self.net.neighbor_limits or []),
            "max_in_points": max_in,
            "batch_limit_points": limit,
        }


def _read_metrics(out: Path) -> list[dict]:
    from cgisnet.io.layout import RunLayout
    from cgisnet.train.records import MetricsLog

    return MetricsLog(RunLayout(out).metrics).read()


def _stored_calibration(state: dict, path: Path) -> tuple[int, int]:
    """(max_in_points, batch_limit_points) of a stage-1 `last.pt`, checked: a resumed run must
    batch exactly as the run that wrote it."""
    calibration = state.get("calibration")
    fields = ("max_in_points", "batch_limit_points")
    values = [calibration.get(f) if isinstance(calibration, dict) else None for f in fields]
    if not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in values):
        raise FormatError(
            path,
            "calibration",
            "{max_in_points, batch_limit_points}: positive integers",
            repr(calibration)[:80],
        )
    return values[0], values[1]
