"""Stage-1 configuration (`SegmentationConfig`, nested) and its presets, as data.

| preset | network | what it is |
|---|---|---|
| `paper` | `models.config.PRESETS["paper"]` | docs/paper.md B.3: SGD 1e-2 / 0.98, wd 1e-3, × 0.1 per 150 epochs, 500 epochs, batch ≈ 8 |
| `small` | `models.config.PRESETS["small"]` | CPU minutes on the synthetic world (`cgisnet demo`): 8 cm grid, short epochs |
| `demo` | `models.config.PRESETS["small"]` | `cgisnet demo`: `small` for 6 epochs, validated every 2nd (the 15-minute demo) |
| `bench` | `models.config.PRESETS["small"]` | `cgisnet bench`: `small` trained longer (20 epochs, LR × 0.95 per epoch) |

The learning rate, momentum, weight decay and clipping of `small` are the paper's (they learn on
the synthetic world); only the schedule (8 epochs of 50 steps, LR × 0.9 per epoch), batch (≈ 4
clouds), point cap (3,000) and CPU use (1 torch thread + 2 loader workers: 2 cores) are scaled.
Stage 1 without colour: `--set input.use_colour=false` (the network then takes [1]).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal

from cgisnet.data.inputs import InputConfig
from cgisnet.io.bounds import MAX_COUNT, check_between
from cgisnet.models.config import PRESETS as NETWORKS
from cgisnet.models.config import KPConvConfig
from cgisnet.train.loop import LoopConfig


@dataclass(frozen=True)
class SGDConfig:
    """Stage-1 optimiser (docs/paper.md B.3); the offsets' LR multiplier is the network's
    `deform_lr_factor`."""

    lr: float = 1e-2
    """SGD learning rate."""
    momentum: float = 0.98
    """SGD momentum."""
    weight_decay: float = 1e-3
    """SGD weight decay (base default)."""
    lr_decay_per_epoch: float = 0.1 ** (1 / 150)
    """LR multiplier after every epoch (× 0.1 every 150 epochs)."""
    grad_clip_value: float | None = 100.0
    """Clip gradients by value (`clip_grad_value_`); None = no clipping."""

    def __post_init__(self) -> None:
        if not self.lr > 0:
            raise ValueError(f"lr must be > 0, got {self.lr}")
        if not 0 <= self.momentum < 1:  # momentum 1 never forgets a gradient: the steps diverge
            raise ValueError(f"momentum must be in [0, 1), got {self.momentum}")
        if not self.weight_decay >= 0:
            raise ValueError(f"weight_decay must be >= 0, got {self.weight_decay}")
        if not 0 < self.lr_decay_per_epoch <= 1:
            raise ValueError(f"lr_decay_per_epoch must be in (0, 1], got {self.lr_decay_per_epoch}")
        if self.grad_clip_value is not None and not self.grad_clip_value > 0:
            raise ValueError(f"grad_clip_value must be > 0 or null, got {self.grad_clip_value}")


@dataclass(frozen=True)
class SegmentationBatchConfig:
    """How stage-1 batches are made."""

    epoch_steps: int | None = 500
    """Optimiser steps per epoch (per rank); None = one pass over the train split. docs/paper.md B.3: the
    real value is UNCONFIRMED (git holds the debug value 10; KPConv's default is 500)."""
    batch_num: float = 8.0
    """Target mean clouds per batch; the point budget is calibrated to it ("batch 8")."""
    neighbor_untouched_ratio: float = 0.9
    """Neighbour limits keep this fraction of neighbourhoods uncut (docs/paper.md A.7)."""
    calibration_clouds: int = 300
    """Train clouds (seeded subset) used to calibrate the neighbour limits."""
    random_grid_rotation: bool = True
    """Randomly rotated pooling grids in training (docs/paper.md A.7); validation never rotates."""

    def __post_init__(self) -> None:
        if self.epoch_steps is not None and self.epoch_steps < 1:
            raise ValueError(f"epoch_steps must be >= 1 or null, got {self.epoch_steps}")
        if self.batch_num < 1 or self.calibration_clouds < 1:
            raise ValueError("need batch_num >= 1 and calibration_clouds >= 1")
        check_between("batch_num", self.batch_num, 1, 4096)  # clouds per batch
        check_between("calibration_clouds", self.calibration_clouds, 1, MAX_COUNT)
        if self.epoch_steps is not None:
            check_between("epoch_steps", self.epoch_steps, 1, MAX_COUNT)
        if not 0 < self.neighbor_untouched_ratio <= 1:
            raise ValueError(
                f"neighbor_untouched_ratio must be in (0, 1], got {self.neighbor_untouched_ratio}"
            )


@dataclass(frozen=True)
class SegmentationConfig:
    """Everything stage 1 depends on."""

    name: str = "stage 1 (paper)"
    """The run's name in logs and summaries."""
    network: KPConvConfig = field(default_factory=KPConvConfig)
    """The KP-FCNN; its `in_features_dim` follows `input.use_colour`."""
    train_on: Literal["frames", "keyframes"] = "frames"
    """"frames": every usable candidate frame of the train scans (every 15th frame, as the
    official stage 1, docs/paper.md B.2, E.6; the build stores them unless `segmentation_frames` is off),
    "keyframes": the 0.7 m keyframes only. Validation uses the val keyframes either way."""
    input: InputConfig = field(default_factory=lambda: InputConfig(max_points=None))
    """Point cap (None: the 80th percentile of the train clouds, docs/paper.md A.7), colour, data seed
    (point caps and grid rotations, drawn per (epoch, cloud))."""
    optimiser: SGDConfig = field(default_factory=SGDConfig)
    """SGD and its schedule."""
    batches: SegmentationBatchConfig = field(default_factory=SegmentationBatchConfig)
    """Steps per epoch, batch size, calibration."""
    loop: LoopConfig = field(default_factory=lambda: LoopConfig(epochs=500, checkpoint_every=50))
    """Epochs, checkpoints, CPU use; `loop.seed` seeds the batch order and calibration subset."""

    def __post_init__(self) -> None:
        if self.loop.epochs < 1:  # stage 1 validates no untrained network: 0 epochs write nothing
            raise ValueError(f"loop.epochs must be >= 1 for stage 1, got {self.loop.epochs}")

    def resolved_network(self) -> KPConvConfig:
        """The network with the input width of `input.use_colour`."""
        return replace(self.network, in_features_dim=self.input.in_features_dim)


_SMALL = SegmentationConfig(
    name="stage 1 (small)",
    network=NETWORKS["small"],
    input=InputConfig(max_points=3000),
    optimiser=SGDConfig(lr_decay_per_epoch=0.9),
    batches=SegmentationBatchConfig(epoch_steps=50, batch_num=4.0, calibration_clouds=60),
    loop=LoopConfig(epochs=8, checkpoint_every=0, num_workers=2, num_threads=1),
)

PRESETS: dict[str, SegmentationConfig] = {
    "paper": SegmentationConfig(network=NETWORKS["paper"]),
    "small": _SMALL,
    "demo": replace(
        _SMALL,
        name="stage 1 (demo)",
        loop=replace(_SMALL.loop, epochs=6, val_every=2),  # a validation pass costs 1/3 epoch
    ),
    "bench": replace(
        _SMALL,
        name="stage 1 (bench)",
        optimiser=SGDConfig(lr_decay_per_epoch=0.95),
        loop=replace(_SMALL.loop, epochs=20),
    ),
}
"""Named stage-1 configurations."""
