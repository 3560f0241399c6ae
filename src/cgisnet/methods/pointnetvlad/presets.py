"""PointNetVLAD's training config and presets (data), and its `PointMethod` for `train-point`.

| preset | what it is |
|---|---|
| `paper` | [PNV] as CGiS ran it (docs/paper.md K3.1–K3.3): the builder's copy of the authors' 4,096-point clouds (`reads = points4096`), as stored (`normalise = none`: un-meaned camera frame, the authors' loader did not normalise), 2 queries × (2 pos + 18 neg + 1 other) per step, hardest positive, margins 0.5/0.2, Adam lr 1e-5 (the effective rate, docs/paper.md K3.3 DERIVED), 20 epochs. Needs a GPU. |
| `cgis_tuples` | `paper` with the CGiS sampler's 2 + 6 + 1 tuples. |
| `oxford_norm` | `paper` with the Oxford-style input (zero-mean, scaled into [−1, 1]). |
| `demo` | the demo's CPU-size run (about a minute on 2 cores): the 4,096-point clouds cut to 256 points, a narrower net (256-d per-point features, 16 clusters; 256-d output as [PNV]), 2 + 6 + 1, lr 1e-4, 64 tuples × 3 epochs. On the demo world it scores as the full-width net on 1,024 points does, at a sixth of the time (docs/baselines.md). |
| `tiny` | tests: the keyframe clouds (`reads = clouds`) with their centroid added back (`normalise = camera`: the same camera frame), 256 points, a narrow net (64-d features, 8 clusters, 32-d output), 2 + 4 + 1, lr 1e-3, 4 tuples × 3 epochs. |

Training loads what the describer reads (`model.reads`), so a net is trained on its evaluation
input.

Not in any preset (stated in docs): [PNV]'s hard-negative mining from cached latent vectors after
the first epochs (the negatives here are the sampler's random ones).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from cgisnet.data.tuple_config import TupleConfig
from cgisnet.methods.point.config import PointAdamConfig, PointTrainingConfig
from cgisnet.methods.point.spec import PointMethod
from cgisnet.methods.pointnetvlad.network import (
    POINTNETVLAD_KIND,
    PointNetVLAD,
    PointNetVLADConfig,
    PointNetVLADDescriber,
    build_pointnetvlad,
    prepare_points,
)
from cgisnet.train.loop import LoopConfig


@dataclass(frozen=True)
class PointNetVLADTrainConfig:
    """Everything a PointNetVLAD training run depends on."""

    name: str = "PointNetVLAD"
    """Method name recorded in checkpoints and results."""
    model: PointNetVLADConfig = field(default_factory=PointNetVLADConfig)
    """The network and its input (points, normalisation, widths)."""
    training: PointTrainingConfig = field(default_factory=PointTrainingConfig)
    """Tuples, loss, optimiser, steps, validation."""
    loop: LoopConfig = field(default_factory=lambda: LoopConfig(epochs=20))
    """Epochs ([PNV] MAX_EPOCH = 20), validation, CPU use; `loop.seed` seeds the weights."""


_PAPER = PointNetVLADTrainConfig(
    name="PointNetVLAD (paper)",
    model=PointNetVLADConfig(reads="points4096", normalise="none"),
    training=PointTrainingConfig(
        tuples=TupleConfig(num_positives=2, num_negatives=18),
        optimiser=PointAdamConfig(lr=1e-5),
        queries_per_step=2,
    ),
)
_CGIS_TUPLES = replace(
    _PAPER,
    name="PointNetVLAD (CGiS tuples)",
    training=replace(_PAPER.training, tuples=TupleConfig(num_positives=2, num_negatives=6)),
)
_DEMO = replace(
    _CGIS_TUPLES,
    name="PointNetVLAD (demo)",
    model=replace(_PAPER.model, num_points=256, feature_dim=256, cluster_size=16),
    training=replace(
        _CGIS_TUPLES.training, optimiser=PointAdamConfig(lr=1e-4), max_tuples_per_epoch=64
    ),
    loop=LoopConfig(epochs=3),
)
_TINY = replace(
    _DEMO,
    name="PointNetVLAD (tiny)",
    model=replace(
        _PAPER.model,
        reads="clouds",
        normalise="camera",
        num_points=256,
        feature_dim=64,
        cluster_size=8,
        output_dim=32,
    ),
    training=replace(
        _DEMO.training,
        tuples=TupleConfig(num_positives=2, num_negatives=4),
        optimiser=PointAdamConfig(lr=1e-3),
        max_tuples_per_epoch=4,
    ),
    loop=LoopConfig(epochs=3),
)

PRESETS: dict[str, PointNetVLADTrainConfig] = {
    "paper": _PAPER,
    "cgis_tuples": _CGIS_TUPLES,
    "oxford_norm": replace(
        _PAPER,
        name="PointNetVLAD (Oxford normalisation)",
        model=replace(_PAPER.model, normalise="oxford"),
    ),
    "demo": _DEMO,
    "tiny": _TINY,
}
"""Named PointNetVLAD configurations."""


def _reads(model_cfg: PointNetVLADConfig) -> str:
    return model_cfg.reads


POINTNETVLAD_METHOD = PointMethod(
    key="pointnetvlad",
    label="PointNetVLAD",
    kind=POINTNETVLAD_KIND,
    config_cls=PointNetVLADTrainConfig,
    presets=PRESETS,
    default_preset="paper",
    build_network=build_pointnetvlad,
    network_config_cls=PointNetVLADConfig,
    network_cls=PointNetVLAD,
    describer_cls=PointNetVLADDescriber,
    prepare=prepare_points,
    reads=_reads,
)
"""PointNetVLAD as `train-point --method pointnetvlad` runs it."""
