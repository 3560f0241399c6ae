"""How a point-cloud baseline is trained: its tuples, loss, optimiser and steps (method-free).

Every point baseline's config (a frozen dataclass) has four sections: `name`, `model` (the
method's own), `training` (`PointTrainingConfig`, here) and `loop` (`LoopConfig`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from cgisnet.data.tuple_config import TupleConfig
from cgisnet.losses.quadruplet_squared import POSITIVE_CHOICES


@dataclass(frozen=True)
class QuadrupletConfig:
    """[PNV]'s lazy quadruplet loss on squared L2 (docs/paper.md K3.3)."""

    margin: float = 0.5
    """m₁ of the query–negative hinge."""
    second_margin: float = 0.2
    """m₂ of the other-negative hinge."""
    positive: str = "hardest"
    """Positive in both hinges: "hardest" (farthest, [PNV]'s default) or "best" (closest: the
    original TF PointNetVLAD, DH3D)."""

    def __post_init__(self) -> None:
        if self.margin < 0 or self.second_margin < 0:
            raise ValueError(f"margins must be >= 0, got {self.margin}, {self.second_margin}")
        if self.positive not in POSITIVE_CHOICES:
            raise ValueError(f"positive must be one of {POSITIVE_CHOICES}, got {self.positive!r}")


@dataclass(frozen=True)
class PointAdamConfig:
    """Adam, as [PNV] (no weight decay, constant rate)."""

    lr: float = 1e-5
    """Learning rate ([PNV]'s effective 1e-5, docs/paper.md K3.3 DERIVED)."""
    weight_decay: float = 0.0
    """Coupled L2 weight decay (torch.optim.Adam)."""
    lr_decay: float = 1.0
    """Learning rate × this after every epoch (1 = constant)."""

    def __post_init__(self) -> None:
        if not self.lr > 0 or not self.weight_decay >= 0 or not 0 < self.lr_decay <= 1:
            raise ValueError(f"need lr > 0, weight_decay >= 0, lr_decay in (0, 1]; got {self}")


@dataclass(frozen=True)
class PointTrainingConfig:
    """How a point baseline is trained (method-independent)."""

    tuples: TupleConfig = field(default_factory=lambda: TupleConfig(num_negatives=18))
    """Positives, negatives (the paper's 2 + 18 + 1; CGiS's sampler 2 + 6 + 1), n* rule, seed."""
    loss: QuadrupletConfig = field(default_factory=QuadrupletConfig)
    optimiser: PointAdamConfig = field(default_factory=PointAdamConfig)
    queries_per_step: int = 2
    """Tuples per optimiser step ([PNV] BATCH_NUM_QUERIES = 2); the loss is their mean."""
    max_tuples_per_epoch: int | None = None
    """Cap on the tuples of an epoch (None: every anchor once)."""
    train_variation: bool = False
    """Each training load draws a fresh point subset (False: the fixed evaluation subset, as the
    authors' fixed 4,096-point files)."""
    val_split: str = "val"
    """Split whose Recall@1 picks the best checkpoint."""
    batch_clouds: int = 8
    """Clouds per forward pass when validating."""

    def __post_init__(self) -> None:
        if self.queries_per_step < 1 or self.batch_clouds < 1:
            raise ValueError("queries_per_step and batch_clouds must be >= 1")
        if self.max_tuples_per_epoch is not None and self.max_tuples_per_epoch < 1:
            raise ValueError(
                f"max_tuples_per_epoch must be >= 1 or null, got {self.max_tuples_per_epoch}"
            )


INPUT_NAMES = {
    "clouds": "keyframe clouds",
    "points4096": "4,096-point clouds",
    "points8192": "8,192-point clouds",
}
"""What a point method may read (`PointMethod.reads`), as provenance names it."""
