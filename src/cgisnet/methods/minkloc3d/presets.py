"""MinkLoc3D's training config and presets (data), and its `PointMethod` for `train-point`.

The CGiS authors' record: "chkp_40, Adam, Hard Triplet loss, 4096-pts no color", lr 1e-5 the
reported of three rates (docs/paper.md K4.1); the rest is [ML1]'s `config_baseline.txt` as far as
it fits the generic point task.

**Batches and loss.** A step stacks the members of `training.queries_per_step` tuples of the
build's `TupleSampler` (query, positives, negatives, other negative). Every member is an anchor
of [ML1]'s batch-hard triplet (`losses.batch_hard_triplet`, margin 0.2, swap, Euclidean, mean of
the non-zero triplets) with masks over *all* pairs of the batch from the build's ground truth
(`batch_masks`), as [ML1] masks its whole batch: positive = the keyframe's positives (same scan,
< 2 m); negative = its same-scan negatives (> 4 m) and every keyframe of another scene (and, only
when `training.tuples.rescan_negatives > 0`, of another scan of its scene); anything else — the
same keyframe, same scan 2–4 m, a rescan of the room — is neither. A member with no positive or
no negative in the batch is no anchor. `training.loss` (the quadruplet's) is not read.

| preset | what it is |
|---|---|
| `paper` | the authors' run: [ML1] `MinkFPN_GeM`, q 0.01 on the metric 4,096-point clouds, Adam lr 1e-5, weight decay 1e-3, 40 epochs, 8 tuples (1 + 1 + 1) per step = 8 positive pairs ([ML1]'s first batch of 16) + 16 negatives, [ML1]'s aug_mode 1. GPU only. |
| `metric` | `paper` with q 0.04 m (a step that suits metric indoor clouds, docs/paper.md K4.4) and [ML1]'s lr 1e-3. |
| `demo` | `metric` at CPU size on the synthetic world: keyframe clouds (`reads = clouds`), 4 tuples per step, 32 tuples × 2 epochs. |
| `tiny` | tests: keyframe clouds, 256 points, q 0.1, planes 8, 16, 16, 16-d output, 2 tuples (2 + 2 + 1) per step, lr 1e-3. |

Training loads what the describer reads (`model.network.reads`: `paper` and `metric` the
4,096-point clouds), so a net is trained on its evaluation input.

Not available in the generic task (stated in docs): [ML1]'s MultiStepLR (× 0.1 at epoch 30; the
rate here is constant) and its batch expansion (16 → 256 when fewer than 70 % of the triplets
are non-zero; the batch here is fixed).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import torch

from cgisnet.data.tuple_config import TupleConfig
from cgisnet.losses.batch_hard_triplet import BatchHardTripletConfig, batch_hard_triplet_loss
from cgisnet.methods.minkloc3d.augment import MinkLoc3DAugmentConfig, prepare_minkloc3d
from cgisnet.methods.minkloc3d.describer import (
    METRIC_QUANTIZATION_M,
    MINKLOC3D_KIND,
    MinkLoc3DConfig,
    MinkLoc3DDescriber,
    build_minkloc3d,
)
from cgisnet.methods.minkloc3d.network import MinkFPNGeM
from cgisnet.methods.point.config import PointAdamConfig, PointTrainingConfig
from cgisnet.methods.point.spec import PointMethod
from cgisnet.train.loop import LoopConfig


@dataclass(frozen=True)
class MinkLoc3DModelConfig:
    """The network with its input rule, its loss and the training augmentation."""

    network: MinkLoc3DConfig = field(default_factory=MinkLoc3DConfig)
    """Quantisation, widths, points, what the describer reads (saved with every checkpoint)."""
    loss: BatchHardTripletConfig = field(default_factory=BatchHardTripletConfig)
    """The batch-hard triplet's margin and swap."""
    augment: MinkLoc3DAugmentConfig = field(default_factory=MinkLoc3DAugmentConfig)
    """What a training load does to the points (with `training.train_variation` only)."""


@dataclass(frozen=True)
class MinkLoc3DTrainConfig:
    """Everything a MinkLoc3D training run depends on."""

    name: str = "MinkLoc3D"
    """Method name recorded in checkpoints and results."""
    model: MinkLoc3DModelConfig = field(default_factory=MinkLoc3DModelConfig)
    """The network, its input, its loss and the augmentation."""
    training: PointTrainingConfig = field(default_factory=PointTrainingConfig)
    """Tuples (which make the batches), optimiser, steps, validation (its `loss` is unused)."""
    loop: LoopConfig = field(default_factory=lambda: LoopConfig(epochs=40))
    """Epochs ("chkp_40"), validation, CPU use; `loop.seed` seeds the weights."""


def batch_masks(sampler, members: list[int], rescans_negative: bool = False):
    """(positive, negative) boolean (M, M) masks of a batch of keyframes (global indices of
    `sampler`, one row per batch member; see the module docstring)."""
    idx = np.asarray(members, np.int64)
    scene, scan = sampler.scene_of[idx], sampler.scan_of[idx]
    other_scene = scene[:, None] != scene[None, :]
    pos = np.stack([np.isin(idx, sampler.positives[i]) for i in idx])
    neg = np.stack([np.isin(idx, sampler.negatives[i]) for i in idx]) | other_scene
    if rescans_negative:
        neg |= ~other_scene & (scan[:, None] != scan[None, :])
    same = idx[:, None] == idx[None, :]
    return torch.from_numpy(pos & ~same), torch.from_numpy(neg & ~same & ~pos)


def minkloc3d_step_loss(net, batch: torch.Tensor, group, sampler, cfg) -> tuple[Any, Any]:
    """(objective, per-anchor losses) of one step (the `PointMethod.step_loss` hook)."""
    members = [m for t in group for m in t.members()]
    pos, neg = batch_masks(sampler, members, cfg.training.tuples.rescan_negatives > 0)
    result = batch_hard_triplet_loss(net(batch), pos, neg, cfg.model.loss)
    return result.loss, result.per_anchor


_PAPER = MinkLoc3DTrainConfig(
    name="MinkLoc3D (paper)",
    training=PointTrainingConfig(
        tuples=TupleConfig(num_positives=1, num_negatives=1),
        optimiser=PointAdamConfig(lr=1e-5, weight_decay=1e-3),
        queries_per_step=8,
        train_variation=True,
    ),
)
_METRIC = replace(
    _PAPER,
    name="MinkLoc3D (q 0.04 m)",
    model=replace(_PAPER.model, network=MinkLoc3DConfig(quantization_m=METRIC_QUANTIZATION_M)),
    training=replace(_PAPER.training, optimiser=PointAdamConfig(lr=1e-3, weight_decay=1e-3)),
)
_DEMO = replace(
    _METRIC,
    name="MinkLoc3D (demo)",
    model=replace(_METRIC.model, network=replace(_METRIC.model.network, reads="clouds")),
    training=replace(_METRIC.training, queries_per_step=4, max_tuples_per_epoch=32),
    loop=LoopConfig(epochs=2),
)
_TINY = replace(
    _DEMO,
    name="MinkLoc3D (tiny)",
    model=replace(
        _DEMO.model,
        network=MinkLoc3DConfig(
            quantization_m=0.1,
            planes=(8, 16, 16),
            feature_size=16,
            output_dim=16,
            num_points=256,
            reads="clouds",
        ),
    ),
    training=replace(
        _DEMO.training,
        tuples=TupleConfig(num_positives=2, num_negatives=2),
        optimiser=PointAdamConfig(lr=1e-3),
        queries_per_step=2,
        max_tuples_per_epoch=4,
    ),
    loop=LoopConfig(epochs=3),
)

PRESETS: dict[str, MinkLoc3DTrainConfig] = {
    "paper": _PAPER,
    "metric": _METRIC,
    "demo": _DEMO,
    "tiny": _TINY,
}
"""Named MinkLoc3D configurations."""


def _build(model: MinkLoc3DModelConfig, seed: int):
    return build_minkloc3d(model.network, seed)


def _settings(model: MinkLoc3DModelConfig, settings: dict[str, Any]) -> dict[str, Any]:
    """The task's settings with the quadruplet's fields replaced by this method's loss."""
    out = {k: v for k, v in settings.items() if k not in ("positive", "margins")}
    loss = model.loss
    out["loss"] = (
        f"batch-hard triplet, margin {loss.margin:g}, "
        f"{'swap' if loss.swap else 'no swap'}, Euclidean"
    )
    if settings.get("train_variation"):
        out["augment"] = model.augment.summary()
    return out


def _reads(model: MinkLoc3DModelConfig) -> str:
    return model.network.reads


MINKLOC3D_METHOD = PointMethod(
    key="minkloc3d",
    label="MinkLoc3D",
    kind=MINKLOC3D_KIND,
    config_cls=MinkLoc3DTrainConfig,
    presets=PRESETS,
    default_preset="paper",
    build_network=_build,
    network_config_cls=MinkLoc3DConfig,
    network_cls=MinkFPNGeM,
    describer_cls=MinkLoc3DDescriber,
    prepare=prepare_minkloc3d,
    step_loss=minkloc3d_step_loss,
    reads=_reads,
    settings=_settings,
)
"""MinkLoc3D as `train-point --method minkloc3d` runs it."""
