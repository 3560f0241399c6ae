"""Indoor DH3D's training config and presets (data), and its `PointMethod` for `train-point`.

How the CGiS authors trained DH3D on ScanNetPR is not recorded (docs/paper.md K5.3). The choice
here: the **global objective end to end** — backbone and global head trained together from
random weights by the lazy quadruplet loss alone, no local (descriptor/detector) loss and no
detection head. Upstream DH3D instead freezes a backbone trained first by its local losses.

| preset | what it is |
|---|---|
| `paper` | FD-SLAM's global stage (docs/paper.md K5.2) on ScanNetPR: the builder's 8,192-point clouds (`reads = points8192`), xyz + rgb, 1 query × (2 pos + 4 neg + 1 other) per step, best positive, margins 0.5/0.2 on squared L2, Adam lr 1e-4 × 0.9 per epoch (the fork: per 20k steps), weight decay 1e-5, 10 epochs, a fresh resampling + Jitter (σ 0.01, clip 0.1) per load, no rotation. Needs a GPU. |
| `rotate_3d` | `paper` plus the uniform random 3-D rotation the fork's config names (`Rotate3D`) but its code never applied. |
| `demo` | a CPU-size run on the synthetic world: the keyframe clouds (`reads = clouds`) cut to 1,024 points (FPS 128), 32 tuples × 2 epochs. |
| `tiny` | tests: the keyframe clouds, 256 points (FPS 32), narrow widths (16-d features, 4 clusters, 16-d output), 2 + 4 + 1, lr 1e-3. |

Training loads what the describer reads (`model.network.reads`), so a net is trained on its
evaluation input; DH3D's resampling rule (`dh3d_points`) applies to either (an 8,192-point cloud
is taken whole at 8,192 points). The smaller presets read the keyframe clouds: the 1,024 (256)
nearest the centroid of a padded 8,192-point cloud would include its duplicates.

Augmentation (training loads only, `training.train_variation = true`): xyz + clip(σ·N(0, 1),
±clip) per point and axis, then (`rotation = "random_3d"`) one rotation R = Rz(a)·Ry(b)·Rx(c) with
a, b, c uniform in [−π, π) about the centroid; colour is never changed.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np

from cgisnet.data.inputs import canonicalise, content_key, draw_rng, sample_of
from cgisnet.data.tuple_config import TupleConfig
from cgisnet.io.cloud import Cloud
from cgisnet.methods.dh3d.describer import IndoorDH3DDescriber, dh3d_points
from cgisnet.methods.dh3d.network import (
    DH3D_KIND,
    DH3D_NAME,
    IndoorDH3D,
    IndoorDH3DConfig,
    build_indoor_dh3d,
)
from cgisnet.methods.point.config import PointAdamConfig, PointTrainingConfig, QuadrupletConfig
from cgisnet.methods.point.spec import PointMethod
from cgisnet.train.loop import LoopConfig


@dataclass(frozen=True)
class DH3DAugmentConfig:
    """What a training load does to the points (DH3D's `core/augment.py`; evaluation: nothing)."""

    jitter_sigma: float = 0.01
    """σ of the per-point Gaussian jitter of xyz, metres (the fork's `Jitter`; upstream 0.05)."""
    jitter_clip: float = 0.1
    """The jitter is clipped to ± this, metres."""
    rotation: Literal["none", "random_3d"] = "none"
    """"none" (what the fork's global training ran) or "random_3d" (its configured `Rotate3D`:
    Euler z, y, x angles uniform in [−π, π))."""

    def __post_init__(self) -> None:
        if self.jitter_sigma < 0 or self.jitter_clip < 0:
            raise ValueError("jitter_sigma and jitter_clip must be >= 0")
        if self.rotation not in ("none", "random_3d"):
            raise ValueError(f"rotation must be 'none' or 'random_3d', got {self.rotation!r}")


@dataclass(frozen=True)
class DH3DModelConfig:
    """The network with its input rule, and the training augmentation."""

    network: IndoorDH3DConfig = field(default_factory=IndoorDH3DConfig)
    """Points, colour scaling, neighbourhoods and widths (saved with every checkpoint)."""
    augment: DH3DAugmentConfig = field(default_factory=DH3DAugmentConfig)
    """Jitter and rotation of training loads."""


@dataclass(frozen=True)
class IndoorDH3DTrainConfig:
    """Everything an Indoor DH3D training run depends on."""

    name: str = "Indoor DH3D"
    """Method name recorded in checkpoints and results."""
    model: DH3DModelConfig = field(default_factory=DH3DModelConfig)
    """The network, its input and the augmentation."""
    training: PointTrainingConfig = field(default_factory=PointTrainingConfig)
    """Tuples, loss, optimiser, steps, validation."""
    loop: LoopConfig = field(default_factory=lambda: LoopConfig(epochs=10))
    """Epochs (the fork's global `max_epochs` = 10), validation, CPU use; `loop.seed` seeds the
    weights."""


def rotation_zyx(a: float, b: float, c: float) -> np.ndarray:
    """Rz(a) · Ry(b) · Rx(c), (3, 3)."""
    ca, sa, cb, sb, cc, sc = np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(c), np.sin(c)
    rz = np.array([[ca, -sa, 0], [sa, ca, 0], [0, 0, 1]])
    ry = np.array([[cb, 0, sb], [0, 1, 0], [-sb, 0, cb]])
    rx = np.array([[1, 0, 0], [0, cc, -sc], [0, sc, cc]])
    return rz @ ry @ rx


def augment_points(
    points: np.ndarray, cfg: DH3DAugmentConfig, rng: np.random.Generator
) -> np.ndarray:
    """Jitter (and rotate) the xyz columns of a (N, C) network input; a new float32 array."""
    out = np.array(points, dtype=np.float64)
    noise = rng.standard_normal((len(out), 3)) * cfg.jitter_sigma
    out[:, :3] += np.clip(noise, -cfg.jitter_clip, cfg.jitter_clip)
    if cfg.rotation == "random_3d":
        centre = out[:, :3].mean(axis=0)
        r = rotation_zyx(*rng.uniform(-np.pi, np.pi, 3))
        out[:, :3] = (out[:, :3] - centre) @ r.T + centre
    return np.ascontiguousarray(out, dtype=np.float32)


def prepare_dh3d(
    model: DH3DModelConfig, cloud: Cloud, key: str | None = None, draw: int | None = None
) -> np.ndarray:
    """A cloud's network input: the evaluation input (`draw` None) or training draw `draw`
    (its own resampling, then the augmentation, both seeded by (key, draw))."""
    points = dh3d_points(cloud, key, model.network, draw)
    if draw is None:
        return points
    name = content_key(canonicalise(sample_of(cloud)).xyz) if key is None else key
    rng = draw_rng(f"{name}\x00augment", model.network.resample_seed, draw)
    return augment_points(points, model.augment, rng)


_PAPER = IndoorDH3DTrainConfig(
    name="Indoor DH3D (paper)",
    model=DH3DModelConfig(IndoorDH3DConfig(reads="points8192")),
    training=PointTrainingConfig(
        tuples=TupleConfig(num_positives=2, num_negatives=4),
        loss=QuadrupletConfig(margin=0.5, second_margin=0.2, positive="best"),
        optimiser=PointAdamConfig(lr=1e-4, weight_decay=1e-5, lr_decay=0.9),
        queries_per_step=1,
        train_variation=True,
        batch_clouds=4,
    ),
)
_DEMO = replace(
    _PAPER,
    name="Indoor DH3D (demo)",
    model=DH3DModelConfig(IndoorDH3DConfig(num_points=1024, stage2_points=128, global_points=128)),
    training=replace(_PAPER.training, max_tuples_per_epoch=32, batch_clouds=8),
    loop=LoopConfig(epochs=2),
)
_TINY = replace(
    _DEMO,
    name="Indoor DH3D (tiny)",
    model=DH3DModelConfig(
        IndoorDH3DConfig(
            num_points=256,
            stage2_points=32,
            global_points=32,
            init_dim=8,
            stage1_dim=16,
            stage2_dim=16,
            local_dim=16,
            global_dim=16,
            attention_dim=32,
            num_clusters=4,
            output_dim=16,
        )
    ),
    training=replace(_DEMO.training, optimiser=PointAdamConfig(lr=1e-3), max_tuples_per_epoch=8),
    loop=LoopConfig(epochs=3),
)

PRESETS: dict[str, IndoorDH3DTrainConfig] = {
    "paper": _PAPER,
    "rotate_3d": replace(
        _PAPER,
        name="Indoor DH3D (random 3-D rotations)",
        model=replace(_PAPER.model, augment=DH3DAugmentConfig(rotation="random_3d")),
    ),
    "demo": _DEMO,
    "tiny": _TINY,
}
"""Named Indoor DH3D configurations."""


def _build(model: DH3DModelConfig, seed: int) -> IndoorDH3D:
    return build_indoor_dh3d(model.network, seed)


def _settings(model: DH3DModelConfig, settings: dict[str, Any]) -> dict[str, Any]:
    """The task's settings and the augmentation's."""
    return {**settings, **_augment_settings(model)}


def _augment_settings(model: DH3DModelConfig) -> dict[str, Any]:
    a = model.augment
    return {
        "jitter": f"{a.jitter_sigma:g}/{a.jitter_clip:g}",
        "rotation": a.rotation,
        "objective": "global only, end to end",
    }


def _reads(model: DH3DModelConfig) -> str:
    return model.network.reads


INDOOR_DH3D_METHOD = PointMethod(
    key="dh3d",
    label=DH3D_NAME,
    kind=DH3D_KIND,
    config_cls=IndoorDH3DTrainConfig,
    presets=PRESETS,
    default_preset="paper",
    build_network=_build,
    network_config_cls=IndoorDH3DConfig,
    network_cls=IndoorDH3D,
    describer_cls=IndoorDH3DDescriber,
    prepare=prepare_dh3d,
    reads=_reads,
    settings=_settings,
)
"""Indoor DH3D as `train-point --method dh3d` runs it."""
