"""Stage-1 configuration (`SegmentationTrainConfig`) and its presets, as data.

| preset | network | what it is |
|---|---|---|
| `paper` | `preset("paper")` | SPEC B.3: SGD 1e-2 / 0.98, wd 1e-3, × 0.1 per 150 epochs, 500 epochs, batch ≈ 8 |
| `small` | `preset("small")` | CPU minutes on the synthetic world (`cgisnet demo`): 8 cm grid, short epochs |

The learning rate, momentum, weight decay and clipping of `small` are the paper's (they learn on
the synthetic world); only the schedule (12 epochs of 50 steps, LR × 0.9 per epoch), batch (≈ 4
clouds), point cap (3,000) and CPU use (1 torch thread + 2 loader workers: 2 cores) are scaled.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

from cgisnet.models.config import KPConvConfig, preset


@dataclass(frozen=True)
class SegmentationTrainConfig:
    """Stage-1 optimisation and data settings (the network is a separate `KPConvConfig`; the
    offsets' LR multiplier is its `deform_lr_factor`)."""

    epochs: int = 500
    """Epochs to train in total (SPEC B.3: max_epoch = 500); a resumed run stops here too."""
    epoch_steps: int | None = 500
    """Optimiser steps per epoch (per rank); None = one pass over the train split. SPEC B.3: the
    real value is UNCONFIRMED (git holds the debug value 10; KPConv's default is 500)."""
    batch_num: float = 8.0
    """Target mean clouds per batch; the point budget is calibrated to it ("batch 8")."""
    lr: float = 1e-2
    """SGD learning rate (SPEC B.3)."""
    momentum: float = 0.98
    """SGD momentum (SPEC B.3)."""
    weight_decay: float = 1e-3
    """SGD weight decay (SPEC B.3, base default)."""
    lr_decay_per_epoch: float = 0.1 ** (1 / 150)
    """LR multiplier after every epoch (× 0.1 every 150 epochs)."""
    grad_clip_value: float | None = 100.0
    """Clip gradients by value (`clip_grad_value_`); None = no clipping."""
    max_in_points: int | None = None
    """Random point cap per cloud; None = calibrate as the 80th percentile of train sizes."""
    neighbor_untouched_ratio: float = 0.9
    """Neighbour limits keep this fraction of neighbourhoods uncut (SPEC A.7)."""
    calibration_clouds: int = 300
    """Train clouds (seeded subset) used to calibrate the neighbour limits."""
    random_grid_rotation: bool = True
    """Randomly rotated pooling grids in training (SPEC A.7); evaluation never rotates."""
    num_workers: int = 0
    """DataLoader worker processes (pyramids and neighbours are built there)."""
    seed: int = 0
    """Seeds batch order, point caps and grid rotations, as pure functions of (seed, epoch)."""
    device: str = "auto"
    """`auto` (CUDA if available), `cpu` or `cuda[:i]`."""
    checkpoint_every: int = 50
    """Also keep `epoch_XXXX.pt` every this many epochs (SPEC B.3: 50); 0 = only last/best."""
    num_threads: int | None = None
    """torch intra-op CPU threads during the run (None = leave torch's setting). 1 is much faster
    on a small shared CPU: OpenMP threads spin-wait when another process holds a core."""


RESUMABLE_CHANGES: tuple[str, ...] = (
    "epochs", "num_workers", "device", "checkpoint_every", "num_threads",
)  # fmt: skip
"""Fields a resumed run may change (they do not change what an epoch computes)."""

PRESETS: dict[str, tuple[SegmentationTrainConfig, str]] = {
    "paper": (SegmentationTrainConfig(), "paper"),
    "small": (
        SegmentationTrainConfig(
            epochs=12,
            epoch_steps=50,
            batch_num=4.0,
            lr_decay_per_epoch=0.9,
            max_in_points=3000,
            calibration_clouds=60,
            checkpoint_every=0,
            num_workers=2,
            num_threads=1,
        ),
        "small",
    ),
}
"""name → (training config, KPConv preset name)."""


def segmentation_preset(
    name: str, **overrides: Any
) -> tuple[SegmentationTrainConfig, KPConvConfig]:
    """A named preset: (training config with `overrides` replaced, its network config)."""
    if name not in PRESETS:
        raise KeyError(f"unknown stage-1 preset {name!r}; choose from {sorted(PRESETS)}")
    cfg, net = PRESETS[name]
    return replace(cfg, **overrides), preset(net)
