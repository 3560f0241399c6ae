"""Configuration of `cgisnet train-netvlad` (`NetVLADTrainConfig`, nested) and its presets (data).

The CGiS authors ran [NV] `pytorch-NetVlad` (VGG16, K = 64, 224² RGB, Adam, checkpoint of epoch
30) in three variants; two are presets here (docs/paper.md K2.1):

| preset | descriptor | loss | tuples | paper R@1 |
|---|---|---|---|---|
| `paper_reduction_quadruplet` | Linear 32,768 → 256 + L2 | lazy quadruplet, margins 0.5 / 0.2 | anchor + 2 positives + 6 negatives + n* (this project's sampler) | 21.77 % (the paper's number) |
| `paper_triplet` | the 32,768-d VLAD | triplet margin √0.1 on L2, averaged over the negatives ([NV]) | anchor + 2 positives (the closest in descriptor space is used) + 10 negatives ([NV]'s count) | 40.57 % (the same log) |
| `demo` | 256-d, K = 32, 128² | lazy quadruplet | as the paper's | (a few minutes on the synthetic world) |
| `tiny`, `tiny_triplet` | 32-d / 4,096-d, K = 8, 64² | both losses | 2 + 6 (+ 1), 16 per epoch, 2 epochs | (tests; seconds) |

Both paper presets: HED-fine-tuned VGG16 trunk frozen (its conv5_3 maps cached; [NV] fine-tunes
conv5: `--set model.trunk_trainable_from=conv5_1` on a GPU), Adam lr 1e-4 without weight decay
or schedule ([NV]'s Adam branch; its default lr), 4 tuples per step ([NV]'s batch), 30 epochs
([NV]'s default, the authors' chkp_0030), NetVLAD initialised as [NV] `--mode=cluster`
(50,000 local descriptors: 100 of each of 500 training images; faiss k-means, 100 iterations).
Negatives are the sampler's random draws, not [NV]'s hard-negative mining (a deviation).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal

from cgisnet.data.tuple_config import TupleConfig
from cgisnet.methods.netvlad.describer import default_name
from cgisnet.methods.netvlad.network import ImageNetVLADConfig
from cgisnet.train.loop import LoopConfig
from cgisnet.train.optimiser import AdamConfig

TRIPLET_MARGIN = 0.1**0.5
"""[NV]'s margin: `--margin 0.1`, square-rooted because its distances are not squared."""


@dataclass(frozen=True)
class NetVLADLossConfig:
    """The loss over each tuple's descriptors (plain, not squared, L2 distances)."""

    kind: Literal["lazy_quadruplet", "triplet"] = "lazy_quadruplet"
    """"lazy_quadruplet" (PointNetVLAD / CGiS-Net: best positive, hardest negative, plus the n*
    term) or "triplet" ([NV]: the best positive against every negative, averaged)."""
    margin: float = 0.5
    """Margin of the triplet term (lazy quadruplet: α = 0.5; [NV]'s triplet: √0.1)."""
    second_margin: float = 0.2
    """β of the quadruplet's n* term (unused by "triplet")."""

    def __post_init__(self) -> None:
        if not self.margin > 0 or self.second_margin < 0:
            raise ValueError(
                f"need margin > 0 and second_margin >= 0, got {self.margin}, {self.second_margin}"
            )


@dataclass(frozen=True)
class ClusterInitConfig:
    """NetVLAD's starting clusters ([NV] `--mode=cluster`): k-means of L2-normalised conv5_3
    descriptors at random locations of random training images."""

    enabled: bool = True
    """False: PyTorch's default init (uniform centroids, random assignment)."""
    images: int = 500
    """Training images sampled ([NV]: 500)."""
    per_image: int = 100
    """Locations sampled per image ([NV]: 100; at most the map's h × w)."""
    iterations: int = 100
    """faiss k-means iterations ([NV]: 100). faiss trains on at most 256 points per centroid of
    the sample (16,384 at K = 64), as [NV] ran it."""

    def __post_init__(self) -> None:
        if min(self.images, self.per_image, self.iterations) < 1:
            raise ValueError("cluster_init: images, per_image and iterations must be >= 1")


@dataclass(frozen=True)
class MapCacheConfig:
    """The cache of the frozen trunk's maps (`methods.netvlad.features`)."""

    dtype: Literal["float16", "float32"] = "float16"
    """"float16" (0.19 MiB per keyframe at 224²) or "float32"."""
    dir: str | None = None
    """Where caches live (default `<run>/map_cache`); each is a fingerprinted folder, so runs
    may share one."""
    chunk_keyframes: int = 256
    """Keyframes per cache file (the unit of resumption)."""

    def __post_init__(self) -> None:
        if self.chunk_keyframes < 1:
            raise ValueError(f"chunk_keyframes must be >= 1, got {self.chunk_keyframes}")


@dataclass(frozen=True)
class NetVLADTrainConfig:
    """Everything `cgisnet train-netvlad` depends on."""

    name: str | None = None
    """Method name in checkpoints and results; None = from the settings, e.g. "NetVLAD
    (VGG16-HED, 256-d, lazy quadruplet)"."""
    model: ImageNetVLADConfig = field(default_factory=ImageNetVLADConfig)
    """Image size, clusters, reduction, trunk weights and which trunk layers train."""
    cluster_init: ClusterInitConfig = field(default_factory=ClusterInitConfig)
    tuples: TupleConfig = field(default_factory=TupleConfig)
    """Positives, negatives, n*, tuple seed (the builder's tuples/train.json, 2 m / 4 m)."""
    loss: NetVLADLossConfig = field(default_factory=NetVLADLossConfig)
    optimiser: AdamConfig = field(
        default_factory=lambda: AdamConfig(lr=1e-4, weight_decay=0.0, lr_decay=1.0)
    )
    """Adam; [NV]'s Adam branch has no weight decay and no schedule (lr_decay 1)."""
    cache: MapCacheConfig = field(default_factory=MapCacheConfig)
    tuples_per_step: int = 4
    """Tuples per optimiser step ([NV] batchSize 4); the loss is their mean."""
    max_tuples_per_epoch: int | None = None
    """Cap on the tuples of an epoch (None: every anchor once)."""
    batch_images: int = 16
    """Images per trunk batch when caching."""
    val_split: str = "val"
    """Split whose Recall@1 picks the best checkpoint ([NV] validates every epoch too)."""
    loop: LoopConfig = field(default_factory=lambda: LoopConfig(epochs=30))
    """Epochs, validation, CPU threads; `loop.seed` seeds the initial weights and the k-means."""

    def __post_init__(self) -> None:
        if self.tuples_per_step < 1 or self.batch_images < 1:
            raise ValueError(
                f"need tuples_per_step >= 1 and batch_images >= 1, got "
                f"{self.tuples_per_step}, {self.batch_images}"
            )
        if self.max_tuples_per_epoch is not None and self.max_tuples_per_epoch < 1:
            raise ValueError(
                f"max_tuples_per_epoch must be >= 1 or null, got {self.max_tuples_per_epoch}"
            )

    @property
    def method_name(self) -> str:
        return self.name or default_name(self.model, self.loss.kind)


_PAPER = NetVLADTrainConfig()
_PAPER_TRIPLET = replace(
    _PAPER,
    model=ImageNetVLADConfig(reduction_dim=None),
    loss=NetVLADLossConfig(kind="triplet", margin=TRIPLET_MARGIN),
    tuples=TupleConfig(num_negatives=10),
)
_DEMO = replace(
    _PAPER,
    model=ImageNetVLADConfig(image_size=128, num_clusters=32),
    cluster_init=ClusterInitConfig(images=100, per_image=50, iterations=25),
    max_tuples_per_epoch=256,
    optimiser=AdamConfig(lr=1e-3, weight_decay=0.0, lr_decay=1.0),
    loop=LoopConfig(epochs=5),
)
_TINY = replace(
    _PAPER,
    model=ImageNetVLADConfig(image_size=64, num_clusters=8, reduction_dim=32),
    cluster_init=ClusterInitConfig(images=16, per_image=16, iterations=10),
    max_tuples_per_epoch=16,
    batch_images=8,
    cache=MapCacheConfig(chunk_keyframes=16),
    optimiser=AdamConfig(lr=1e-3, weight_decay=0.0, lr_decay=1.0),
    loop=LoopConfig(epochs=2),
)

PRESETS: dict[str, NetVLADTrainConfig] = {
    "paper_reduction_quadruplet": _PAPER,
    "paper_triplet": _PAPER_TRIPLET,
    "demo": _DEMO,
    "tiny": _TINY,
    "tiny_triplet": replace(
        _TINY,
        model=replace(_TINY.model, reduction_dim=None),
        loss=NetVLADLossConfig(kind="triplet", margin=TRIPLET_MARGIN),
    ),
}
"""Named configurations of `cgisnet train-netvlad`."""
