"""Stage-2 configuration (`PlaceConfig`, nested) and the paper's variants as presets
(docs/paper.md choice 9). Presets are data; every variant derives from `default` with `dataclasses.replace`:

| preset | what changes | stage 1 needed |
|---|---|---|
| `default` | the paper's model: levels 0–4 feed the head, colour, 9,000-point cap, the official tuple rules (size quota on negatives, no rescan negatives) | yes (colour) |
| `no_colour` | features [1] (the encoder must be a stage 1 trained without colour) | yes (no colour) |
| `no_geometry` | only levels 2, 3, 4 feed the head | yes (colour) |
| `no_semantics` | no stage 1: the encoder is trained by the place loss alone (no cache) | no |
| `fixed_density` | 4,096 points, no colour (as PointNetVLAD / MinkLoc3D inputs) | yes (no colour) |
| `demo` | small CPU run on the synthetic world (`cgisnet demo`): the official tuple rule without the size quota (a GPU-memory control), lr 1e-3, 4 tuples per step, 5 epochs × 128 tuples, no input variation | yes (stage-1 demo) |
| `demo_no_semantics` | the no-semantics variant at demo size (1 epoch × 32 tuples) | no |
| `bench` | `cgisnet bench`: the demo's rules with the official input variation (4 cached draws), every anchor once per epoch, 4 epochs, LR × 0.9 | yes (stage-1 bench) |
| `bench_no_semantics`, `bench_no_colour`, `bench_no_geometry`, `bench_fixed_density` | the variants at bench size | as their paper presets |
| `study` | `cgisnet study` (the data-scaling study): `bench` without the input variation (one cached draw per keyframe: the cache of 100 train rooms is 5× smaller), at most 1,500 tuples an epoch and 6 epochs, so every train-set size from 25 rooms on gets the same budget | yes (shared by every size) |
| `study_no_semantics`, `study_no_colour`, `study_no_geometry`, `study_fixed_density` | the variants at study size (w/o semantics: 3 epochs × 500 tuples, uncached) | as their paper presets |

Every preset starts NetVLAD's clusters from k-means of the training points (`head_init`); the
official random init is `--set head_init.clusters=random` (it fits far slower: docs/fitting.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal

from cgisnet.data.inputs import InputConfig
from cgisnet.data.tuple_config import OFFICIAL_SIZE_QUOTA, TupleConfig
from cgisnet.methods.cgisnet.place_head import PlaceHeadConfig
from cgisnet.train.loop import LoopConfig
from cgisnet.train.optimiser import AdamConfig


@dataclass(frozen=True)
class LossConfig:
    """The place loss (docs/paper.md D.2)."""

    kind: Literal["lazy_quadruplet", "lazy_triplet"] = "lazy_quadruplet"
    """"lazy_quadruplet" (the paper's) or "lazy_triplet"."""
    margin: float = 0.5
    """α of the triplet term."""
    second_margin: float = 0.2
    """β of the quadruplet (n*) term."""

    def __post_init__(self) -> None:
        if self.margin < 0 or self.second_margin < 0:  # a negative margin rewards confusion
            raise ValueError(
                f"margin and second_margin must be >= 0, got {self.margin}, {self.second_margin}"
            )


@dataclass(frozen=True)
class CacheConfig:
    """The on-disk cache of the frozen encoder's taps (`methods.cgisnet.feature_cache`)."""

    enabled: bool = True
    """Cache the frozen encoder's taps (impossible when the encoder is trained)."""
    dtype: Literal["float16", "float32"] = "float16"
    """"float16" (half the disk, descriptors within `FP16_DESCRIPTOR_TOLERANCE`) or "float32"."""
    dir: str | None = None
    """Where caches live (default `<run>/feature_cache`); each cache is a fingerprinted folder."""
    chunk_keyframes: int = 256
    """Keyframes per cache chunk (the unit of resumption)."""
    variants: int = 4
    """With `train_variation`: training draws cached per train keyframe (each its own point
    subset and grid rotation); a step picks one of them at random for each cloud."""

    def __post_init__(self) -> None:
        if self.chunk_keyframes < 1:
            raise ValueError(f"chunk_keyframes must be >= 1, got {self.chunk_keyframes}")
        if self.variants < 1:
            raise ValueError(f"variants must be >= 1, got {self.variants}")


@dataclass(frozen=True)
class EncoderConfig:
    """Where the encoder comes from."""

    train: bool = False
    """False: the frozen stage-1 encoder (eval mode). True: "w/o semantics", the encoder is
    trained by the place loss from scratch (no stage 1, no decoder, no cache)."""
    preset: str = "paper"
    """KPConv preset of the encoder trained from scratch (only with `train`)."""
    deform_regularizer: bool = True
    """With `train`: add the deformable-kernel regulariser (docs/paper.md A.5) to the loss."""


@dataclass(frozen=True)
class HeadInitConfig:
    """How NetVLAD's clusters start (the projections always keep PyTorch's default init)."""

    clusters: Literal["kmeans", "random"] = "kmeans"
    """"kmeans": centres from k-means of the projected training points and a matching sharp
    assignment (Arandjelović et al.'s NetVLAD init; `NetVLAD.init_from_features`). "random": the
    official code's PyTorch default init (nearly uniform assignment; fits far slower, #15)."""
    sample_clouds: int = 64
    """Training keyframes (evaluation inputs, evenly spaced) whose points feed the k-means."""
    rows_per_level: int = 16384
    """Points drawn per head level from those clouds."""

    def __post_init__(self) -> None:
        if self.sample_clouds < 1 or self.rows_per_level < 1:
            raise ValueError(
                f"sample_clouds and rows_per_level must be >= 1, got {self.sample_clouds}, "
                f"{self.rows_per_level}"
            )


@dataclass(frozen=True)
class PlaceConfig:
    """Everything stage 2 depends on (docs/paper.md C, D; choices 4, 7, 9)."""

    name: str = "CGiS-Net (default)"
    """Method name recorded in checkpoints and results."""
    input: InputConfig = field(default_factory=InputConfig)
    """Point cap (a subset seeded by the keyframe id; docs/paper.md C.4, choice 5) and colour (must
    match the encoder)."""
    head: PlaceHeadConfig = field(default_factory=PlaceHeadConfig)
    """Levels feeding the head (the paper's "w/o geometry": 2, 3, 4), NetVLAD clusters, size."""
    head_init: HeadInitConfig = field(default_factory=HeadInitConfig)
    """NetVLAD's initial clusters (k-means of the data, or the official random init)."""
    tuples: TupleConfig = field(default_factory=TupleConfig)
    """Positives, negatives, the n* rule, rescan negatives, size quota, tuple seed."""
    loss: LossConfig = field(default_factory=LossConfig)
    optimiser: AdamConfig = field(default_factory=AdamConfig)
    cache: CacheConfig = field(default_factory=CacheConfig)
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    train_variation: bool = True
    """Each training load of a cloud draws a fresh point subset under the cap and a fresh
    pooling-grid rotation, as the official loader (docs/paper.md A.7, C.4); evaluation never does. False:
    every load is the deterministic evaluation input."""
    tuples_per_step: int = 1
    """Tuples per optimiser step (the official code: 1); the loss is their mean."""
    max_tuples_per_epoch: int | None = None
    """Cap on the tuples of an epoch (None: every anchor once, as the official sampler)."""
    batch_clouds: int = 8
    """Clouds per encoder batch when filling the cache or describing without it."""
    val_split: str = "val"
    """Split whose Recall@1 picks the best checkpoint (the official code never validated)."""
    loop: LoopConfig = field(default_factory=lambda: LoopConfig(epochs=60))
    """Epochs, validation, CPU use; `loop.seed` seeds the head's initialisation."""

    def __post_init__(self) -> None:
        if self.encoder.train and self.cache.enabled:
            raise ValueError("encoder.train (w/o semantics) cannot cache the encoder taps")
        if self.tuples_per_step < 1 or self.batch_clouds < 1:  # head levels: PlaceHeadConfig
            raise ValueError(
                f"need tuples_per_step >= 1 and batch_clouds >= 1, got {self.tuples_per_step}, "
                f"{self.batch_clouds}"
            )
        if self.max_tuples_per_epoch is not None and self.max_tuples_per_epoch < 1:
            raise ValueError(  # 0 tuples: an epoch that trains nothing, silently
                f"max_tuples_per_epoch must be >= 1 or null, got {self.max_tuples_per_epoch}"
            )


_DEFAULT = PlaceConfig(tuples=TupleConfig(size_quota=OFFICIAL_SIZE_QUOTA))  # the official rules
_NO_TRAINED_ENCODER = dict(encoder=EncoderConfig(train=True), cache=CacheConfig(enabled=False))
_DEMO = replace(
    _DEFAULT,
    name="CGiS-Net (demo)",
    # The official tuple rule (no rescan negatives) without the size quota, the authors' GPU
    # memory control: a CPU has no such limit, and a small world cannot always fill it.
    tuples=TupleConfig(),
    optimiser=AdamConfig(lr=1e-3),
    tuples_per_step=4,
    max_tuples_per_epoch=128,
    train_variation=False,  # the variation's cache doubles the encoder passes (15-minute demo)
    loop=LoopConfig(epochs=5),
)

_BENCH = replace(
    _DEMO,
    name="CGiS-Net (bench)",
    max_tuples_per_epoch=None,  # every anchor once per epoch, as the official sampler
    train_variation=True,
    cache=CacheConfig(variants=4),
    optimiser=AdamConfig(lr=1e-3, lr_decay=0.9),
    loop=LoopConfig(epochs=4),
)


_STUDY = replace(
    _BENCH,
    name="CGiS-Net (study)",
    # One draw per keyframe: 4 cached draws made the 100-room cache 42k clouds (~70 min on one
    # core); the study's budget could not afford that at every size (docs/results.md says so).
    train_variation=False,
    cache=CacheConfig(),
    max_tuples_per_epoch=1500,  # the same budget at every train-set size from 25 rooms on
    loop=LoopConfig(epochs=6),
)


def _ablations(base: PlaceConfig, label: str) -> dict[str, PlaceConfig]:
    """The paper's variants of `base` (Table II): w/o colour, w/o geometry, fixed density."""
    return {
        "no_colour": replace(
            base, name=f"CGiS-Net ({label}w/o colour)", input=replace(base.input, use_colour=False)
        ),
        "no_geometry": replace(
            base, name=f"CGiS-Net ({label}w/o geometry)", head=replace(base.head, levels=(2, 3, 4))
        ),
        "fixed_density": replace(
            base,
            name=f"CGiS-Net ({label}fixed density)",
            input=replace(base.input, max_points=4096, use_colour=False),
        ),
    }


def _small_no_semantics(base: PlaceConfig, label: str, tuples: int, epochs: int) -> PlaceConfig:
    """ "w/o semantics" at CPU size: the `small` encoder trained from scratch on ≤ 2,000 points
    (uncached, so every step runs the encoder: far fewer tuples than `base`)."""
    return replace(
        base,
        name=f"CGiS-Net ({label}, w/o semantics)",
        encoder=EncoderConfig(train=True, preset="small"),
        cache=CacheConfig(enabled=False),
        input=InputConfig(max_points=2000),
        max_tuples_per_epoch=tuples,
        loop=LoopConfig(epochs=epochs),
    )


PRESETS: dict[str, PlaceConfig] = {
    "default": _DEFAULT,
    **_ablations(_DEFAULT, ""),
    "no_semantics": replace(_DEFAULT, name="CGiS-Net (w/o semantics)", **_NO_TRAINED_ENCODER),
    "demo": _DEMO,
    "demo_no_semantics": _small_no_semantics(_DEMO, "demo", tuples=32, epochs=1),
    "bench": _BENCH,
    "bench_no_semantics": _small_no_semantics(_BENCH, "bench", tuples=128, epochs=2),
    **{f"bench_{k}": v for k, v in _ablations(_BENCH, "bench, ").items()},
    "study": _STUDY,
    "study_no_semantics": _small_no_semantics(_STUDY, "study", tuples=500, epochs=3),
    **{f"study_{k}": v for k, v in _ablations(_STUDY, "study, ").items()},
}
"""Named stage-2 configurations."""
